"""The full-field deconvolution's solve (measure/deconvolve.py, measure/_full_kernels.py): the
separable footprints of the generic PSF against the general ones, the preconditioner's symmetry
and definiteness, the solve's iterations and its distance from the converged solution on a
simulated full-field capture, and the defect refit's last round.

One reduced rig (scale 0.2: 979x550 camera, 768x432 panel), one panel truth, one full-field
capture.
"""

from __future__ import annotations

import functools
from types import SimpleNamespace

import numpy as np

from panelrectify.calibrate.calibration import Calibration
from panelrectify.evaluation.truth import low_frequency
from panelrectify.measure import deconvolve as DC
from panelrectify.measure.defects import DefectThresholds
from panelrectify.measure.estimate import measure_full
from panelrectify.measure.footprint import footprints
from panelrectify.measure.frames import prepare_frames
from panelrectify.measure.psf import PixelPSF
from panelrectify.measure.refit import full_field_defects
from panelrectify.simulate import preset_rig
from panelrectify.simulate.frames import simulate_measurement_set
from panelrectify.simulate.panel import make_panel_truth

RIG = preset_rig("paper", scale=0.2)


@functools.lru_cache(maxsize=1)
def _full():
    truth = make_panel_truth(RIG.panel_shape, seed=5)
    ms = simulate_measurement_set(RIG, S=None, seed=5, truth=truth)
    calib = Calibration.from_capture(ms.dots.image, ms.spec)
    corrected, noise, _ = prepare_frames([c.image for c in ms.captures], [d.image for d in ms.darks],
                                         [f.image for f in ms.flats], S=None,
                                         camera_shape=calib.camera_shape,
                                         flat_darks=[d.image for d in ms.flat_darks] or None)
    return calib, corrected[0], noise


def test_separable_footprints_are_the_general_ones():
    psf = PixelPSF.gaussian(0.8, camera_shape=(300, 400)).cropped(3)
    assert DC.separable(psf) is not None
    rng = np.random.default_rng(1)  # non-integer centres, some windows over the frame's edges
    pos = np.stack([rng.uniform(-3.3, 403.2, 4000), np.sort(rng.uniform(-3.1, 303.4, 4000))], axis=1)
    ref = footprints(pos, psf)
    got = DC.Buffers(psf).footprints(pos)
    vals = got["gy"][:, :, None] * got["gx"][:, None, :]
    # float32 values that sum to 1: the two evaluations agree to their rounding (measured 3e-8)
    assert np.abs(vals - ref.values).max() < 1e-6
    assert np.abs(got["inside"] - ref.inside).max() < 1e-6 and (got["inside"] < 1).any()
    assert np.array_equal(got["origin"], ref.origin)
    # a field-dependent PSF (two nodes of different width) is not separable: the general tables
    wide = PixelPSF.gaussian(1.1, camera_shape=(300, 400)).cropped(3)
    two = PixelPSF(np.concatenate([psf.tables, wide.tables], axis=1), psf.oversample, 3, (300, 400), {})
    assert DC.separable(two) is None
    g2 = DC.Buffers(two).footprints(pos)
    assert np.abs(g2["vals"] - footprints(pos, two).values).max() == 0


def test_preconditioner_is_symmetric_and_positive_definite():
    rng = np.random.default_rng(2)
    mask = rng.random((9, 13)) > 0.15  # a grid with holes
    jj, ii = np.nonzero(mask)
    n = len(jj)
    grid = np.full(mask.shape, -1, np.int64)
    grid[jj, ii] = np.arange(n)
    nb, deg = DC.neighbours(grid, jj, ii)
    assert deg.max() == 4 and deg.min() < 4 and (nb[deg < 4] == n).any()
    sp = rng.uniform(0.5, 2.0, n)
    M = np.stack([DC.precondition(e, sp, nb) for e in np.eye(n)], axis=1)  # column by column
    assert np.abs(M - M.T).max() < 1e-12
    # positive definite below c = 1/4; the smallest eigenvalue measured 0.05 (sp >= 0.5)
    assert np.linalg.eigvalsh(M).min() > 0.01
    # beyond 1/4 it need not be: the bound is the real one
    M3 = np.stack([DC.precondition(e, np.ones(n), nb, 0.3) for e in np.eye(n)], axis=1)
    assert np.linalg.eigvalsh(M3).min() < 0


def test_full_field_solve_converges_in_few_iterations_to_the_converged_solution():
    calib, frame, noise = _full()
    res = measure_full(calib, frame, noise)  # the defaults: generic PSF, tol 5e-4
    # from the smooth start with the neighbour preconditioner: 3 iterations per stripe (from
    # b / diag with the inverse diagonal alone: 8 to the same residual)
    assert max(res.info["cg_iterations"]) <= 4
    tight = measure_full(calib, frame, noise, tol=1e-8, iterations=400)
    assert max(tight.info["cg_iterations"]) > 10
    d = res.flux.astype(np.float64) / tight.flux - 1
    ok = np.isfinite(d)
    assert ok.mean() > 0.99
    # against the converged solution: 0.088 % RMS per pixel, 0.0045 % RMS of the 31x31 mean
    # measured (0.13 % and 0.008 % with the inverse diagonal alone, in 7 iterations; the
    # estimator's own error against the truth is 2.5 % and 0.045 %)
    assert np.sqrt(np.mean(d[ok] ** 2)) < 0.002
    assert np.sqrt(np.nanmean(low_frequency(d) ** 2)) < 1e-4
    assert res.info["psf_radius"] == 3  # the generic PSF's 7x7 window (light outside 1.8e-4)


def test_full_field_defects_keep_the_last_rounds_candidates():
    lum = np.ones((60, 60), np.float32)
    sigma = np.full(lum.shape, 0.01, np.float32)
    where = [(10, 12), (30, 31), (45, 50)]  # (x, y), three candidates
    for x, y in where:
        lum[y, x] = 0.5
    rounds = iter([np.array([0.5, 0.5, 1.0]), np.array([1.0, 0.5])])

    def refit(xy):  # round 1 keeps the first two, round 2 only the second of those
        v = next(rounds)
        assert len(v) == len(xy)
        return v, np.full(len(xy), 0.01)

    res = SimpleNamespace(flux=lum.astype(np.float64), refit=refit)
    got = full_field_defects(lum, sigma, res, DefectThresholds())
    # the kinds of the last round belong to its own candidates (before: an IndexError, or a
    # kind given to the wrong pixel)
    assert [(d["x"], d["y"], d["kind"]) for d in got] == [(30, 31, "dim")]
