"""What users run: reading SAM 3D Body outputs and captures, fusion pipeline, teleop, viewer, CLI."""
