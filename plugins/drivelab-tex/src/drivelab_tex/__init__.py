"""TEX-Drive components as drivelab plugins (shared/papers/tex-drive.txt, Sections 3.2-3.3)."""
