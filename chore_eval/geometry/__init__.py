"""Shared geometry: cameras and projection, rotations, mesh sampling, exact mesh distances, the ray
caster, Procrustes."""
