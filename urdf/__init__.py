"""The robot and its cell, described once (importable as `twin.robot`, package data): the
arm (armtwin.urdf), what URDF cannot hold (armtwin.toml) and the cell's layout (cell.toml)."""
