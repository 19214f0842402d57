"""drivelab's first plugins: they prove the plugin mechanism end to end and train for real."""
