"""vshp_ros: control stack of a variable speed hydropower plant for fast frequency reserves."""

__version__ = "0.1.0"
