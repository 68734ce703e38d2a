"""Geometry: gmsh builds the tube wall, end caps and punch; STL out for LIGGGHTS."""
