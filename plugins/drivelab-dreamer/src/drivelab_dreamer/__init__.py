"""Think2Drive (Li et al. 2024; docs/papers.md): DreamerV3 as drivelab plugins."""
