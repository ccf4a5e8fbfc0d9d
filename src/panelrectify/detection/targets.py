"""The printed dot targets of ``../shared/realdata``, as :class:`~panelrectify.pattern.DotGridSpec`.

:func:`ucl_laparoscope_spec` is the UCL grid as its reference image draws it;
:func:`ucl_photographed_spec` the same grid as printed and photographed (fiducials one column
further in); :func:`boofcv_circle_regular_spec` BoofCV's fiducial-free circle grid. Their credit
lines are in ``../shared/realdata/MANIFEST.md``.
"""

from __future__ import annotations

from ..pattern import DotGridSpec

__all__ = ["ucl_laparoscope_spec", "ucl_photographed_spec", "boofcv_circle_regular_spec"]


def ucl_laparoscope_spec() -> DotGridSpec:
    """The printed target of ``realdata/ucl_laparoscope_dotgrid`` (scikit-surgeryimage, BSD-3).

    25 columns × 18 rows of dark dots, 5 mm pitch, dots 2.5 mm across, four fiducial dots 5 mm
    across at (row, col) = (5, 7), (5, 17), (12, 7), (12, 17). Sizes measured on the upstream
    reference pattern ``circles-25x18-r50-s2.png`` (pitch 50 px, dot area 465 px², fiducial 1911 px²).

    The *photographs* in that folder show a target whose fiducials sit one column further in,
    at (row, col) = (5, 8), (5, 16), (12, 8), (12, 16) (as upstream's own detector test has them):
    use :func:`ucl_photographed_spec` for those; with this spec the detector
    refuses them rather than index them wrongly.
    """
    return DotGridSpec(
        cols=25, rows=18, pitch_x=5.0, pitch_y=5.0, origin_x=0.0, origin_y=0.0, dot_size=2.5, unit="mm",
        polarity="dark", fiducials=((7, 5), (17, 5), (7, 12), (17, 12)), fiducial_size=4.9,
        name="UCL laparoscope dot grid (scikit-surgeryimage circles-25x18)",
    )


def boofcv_circle_regular_spec() -> DotGridSpec:
    """The printed target of ``realdata/boofcv_circle_regular`` (BoofCV-Data, CC BY 4.0).

    BoofCV ``CIRCLE_GRID``: 8 rows × 10 columns of black circles, 1.5 cm across, centres 2.5 cm
    apart, no fiducials (identified by the grid's extent).

    >>> s = boofcv_circle_regular_spec()
    >>> s.n_dots, s.pitch, s.fiducials
    (80, 2.5, ())
    """
    return DotGridSpec(
        cols=10, rows=8, pitch_x=2.5, pitch_y=2.5, origin_x=0.0, origin_y=0.0, dot_size=1.5, unit="cm",
        polarity="dark", fiducials=(),
        name="BoofCV CIRCLE_GRID 8x10, diameter 1.5 cm, centre distance 2.5 cm",
    )


def ucl_photographed_spec() -> DotGridSpec:
    """The UCL dot target *as printed and photographed* in ``realdata/ucl_laparoscope_dotgrid``.

    25 columns × 18 rows of dark dots, 5 mm pitch, like
    :func:`ucl_laparoscope_spec`, but with the four fiducials where the
    photographs (and upstream's own detector test) have them: (row, col) = (5, 8), (5, 16),
    (12, 8), (12, 16), i.e. 8 × 7 pitches apart, not the (5, 7) … (12, 17) of the synthetic
    reference image ``circles-25x18-r50-s2.png``. Upstream: scikit-surgeryimage
    ``tests/calibration/test_dotty_grid_utils.py``, ``fiducials = [133, 141, 308, 316]``
    (row-major, 25 per row). Dot and fiducial diameters are measured on the photographs: the
    fiducial's area reads about 9 dots (diameters ~1.9 mm and ~5.7 mm; the reference image has
    2.5 and 4.9 mm).

    >>> s = ucl_photographed_spec()
    >>> s.fiducials, s.orientation_ambiguous
    (((8, 5), (16, 5), (8, 12), (16, 12)), True)
    """
    return DotGridSpec(
        cols=25, rows=18, pitch_x=5.0, pitch_y=5.0, origin_x=0.0, origin_y=0.0, dot_size=1.9, unit="mm",
        polarity="dark", fiducials=((8, 5), (16, 5), (8, 12), (16, 12)), fiducial_size=5.7,
        name="UCL laparoscope dot grid as photographed (fiducials 133, 141, 308, 316)",
    )
