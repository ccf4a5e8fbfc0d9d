"""Finding the dot grid in a capture, by stage: blobs → fiducial → lattice growth (with the window
checks of acceptance) → centroids → dirt checks, orchestrated by :func:`detect_grid` for display
patterns and :func:`detect_printed_grid` for photographed printed targets. Both return one
:class:`GridDetection`; dots left out are :class:`~panelrectify.records.RejectedDot` records.
"""

from ..records import RejectedDot
from .blobs import Blobs, find_blobs, find_dark_blobs
from .centroid import (
    REASONS,
    DotMeasurement,
    ThresholdCentroid,
    WeightedCentroid,
    centroid_threshold,
    centroid_weighted,
    measure_dots,
)
from .pipeline import detect_grid
from .windows import remeasure
from .printed import detect_printed_grid
from .targets import boofcv_circle_regular_spec, ucl_laparoscope_spec, ucl_photographed_spec
from .result import GridDetection

__all__ = [
    "REASONS",
    "Blobs",
    "DotMeasurement",
    "GridDetection",
    "RejectedDot",
    "ThresholdCentroid",
    "WeightedCentroid",
    "boofcv_circle_regular_spec",
    "centroid_threshold",
    "centroid_weighted",
    "detect_grid",
    "detect_printed_grid",
    "find_blobs",
    "find_dark_blobs",
    "measure_dots",
    "remeasure",
    "ucl_laparoscope_spec",
    "ucl_photographed_spec",
]
