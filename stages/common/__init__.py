"""Helpers shared by several stages: image and depth I/O, the unified output layout, geometry."""
