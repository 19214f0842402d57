"""TEX-Drive components as drivelab plugins (TEX-Drive, docs/papers.md; Sections 3.2-3.3)."""
