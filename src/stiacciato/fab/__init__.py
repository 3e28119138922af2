"""Fabrication: G-code for the job's machine (PrusaSlicer for FDM, raster milling for CNC)."""
