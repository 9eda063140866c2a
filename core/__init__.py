"""The ground floor: what every stage shares and that imports no stage.

errors, config (dataclass configs from TOML, with checked ranges), files (atomic writes, safe
reads), frames (coordinate frames, pixels and units), voxels (voxel grids of points in the box
at a camera, and their GridSpec), parallel (jobs on processes or Ray), log (the
package logger), plots (figures written atomically).
"""
