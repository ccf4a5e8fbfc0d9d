"""The σ map's systematic and model terms, measured from the data when a capture is calibrated.

:func:`measure_systematics` is called from one place, :meth:`Calibration.from_capture`. It measures
the centre estimator's bias from an illumination gradient (:mod:`.gradient`: the dots of two
perturbed copies of the capture measured again, in the same windows with the same estimator,
whichever it is, and the illumination gradient at each dot from the dots' fluxes), the
pixel-phase S-curve (the residuals binned by sub-pixel phase) and the model term (the gap between
leave-one-out residuals and the noise alone). Method, limits and measured figures: ``docs/uncertainty.md``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..pattern import DotGridSpec
from .gradient import (BETA_NEIGHBOURS, RAMP_AMPLITUDE, flux_gradient, gradient_bias,
                       gradient_response, local_median, log_area_gradient_panel,
                       log_flux_gradient_panel, panel_to_camera_gradient)

__all__ = ["Systematics", "measure_systematics", "gradient_response", "flux_gradient",
           "log_flux_gradient_panel", "log_area_gradient_panel", "dot_shape_offset",
           "panel_to_camera_gradient", "gradient_bias", "local_median", "RAMP_AMPLITUDE",
           "BETA_NEIGHBOURS", "phase_curve", "difference_noise", "model_gap", "sigma_summary"]

#: the gradient correction's own 1-σ, as a fraction of the correction: the measured bias left after
#: correcting is 8–12 % of the correction on the simulator (docs/uncertainty.md), most of it the
#: pixel-phase term that is counted separately
CORRECTION_REL_SIGMA = 0.05
#: a term is "detected" when its estimate exceeds this many standard errors (the model term,
#: whose false detection would add a whole spurious field, 3: a false rate of 0.13 %)
DETECT_SE = 2.0
MODEL_DETECT_SE = 3.0


@dataclass(frozen=True)
class Systematics:
    """What :func:`measure_systematics` found, per dot and in summary.

    Attributes
    ----------
    correction : (rows, cols, 2) ndarray of float64
        The estimated illumination-gradient bias of each dot's measured centre, camera (x, y) px
        (0 where it could not be estimated); subtracted from the dots when ``corrected``.
    corrected : bool
    sigma_systematic : (rows, cols, 2) ndarray of float64
        1-σ per axis of the centre error that is common to neighbouring dots (so not averaged by
        the fit), camera px: the pixel-phase term plus the uncertainty of the gradient
        correction (or the whole gradient bias where it is not corrected).
    sigma_model : (rows, cols) ndarray of float64
        1-σ per axis of the model's own error at the dots (smoother bias, interpolation), camera
        px; 0 where not detected.
    noise_rel : (rows, cols) ndarray of float64 or None
        The dots' local noise variance over its mean over the used dots (from
        :func:`difference_noise`), None where it could not be measured.
    summary : dict
        JSON-able figures: ``gradient`` (β per axis, px², correction RMS and max), ``phase``
        (S-curve coefficients, RMS, standard error, detected), ``model`` (gap, its standard
        error, detected), ``noise`` (the difference-based noise per dot) and ``notes``.
    """

    correction: np.ndarray
    corrected: bool
    sigma_systematic: np.ndarray
    sigma_model: np.ndarray
    noise_rel: np.ndarray | None = None
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def notes(self) -> list[str]:
        return list(self.summary.get("notes", []))


# ---------------------------------------------------------------------------------- dot shape
def dot_shape_offset(spec: DotGridSpec, model: Any, *, sub: int = 2) -> np.ndarray:
    """The light centre of each dot's image minus the image of its centre, camera px
    ``(rows, cols, 2)`` ((x, y), not numpy axis order), predicted by ``model`` (panel → camera).

    A dot is a uniformly lit square (``dot_size`` or ``fiducial_size`` panel px); its image is
    uniformly bright (light per unit image area is the luminance), so its light centre is the
    area centroid of its image, which a curved map moves off the image of its centre by a
    second-order term (``(s²/24) ∇²p + (s²/12) J ∇ln|det J|``: up to ~1e-3 camera px for a 3 px
    dot on a strong lens at a quarter of full size, a sixteenth of that at full size). Computed
    by splitting each dot into ``(sub·s)²`` cells, each weighted by the area of its mapped
    quadrilateral and placed at the image of its centre.
    """
    ctr = spec.dot_centers()
    fid = spec.fiducial_mask().ravel()
    out = np.zeros((len(ctr), 2))
    for size, sel in ((int(spec.dot_size), ~fid), (int(spec.fiducial_size), fid)):
        if not sel.any():
            continue
        n = max(1, sub * size)
        t = (np.arange(n + 1) / n - 0.5) * size  # cell corners, panel px from the centre
        c = 0.5 * (t[1:] + t[:-1])
        c0 = ctr[sel]
        gx, gy = np.meshgrid(t, t)
        corners = model((c0[:, None, :] + np.stack([gx.ravel(), gy.ravel()], 1)[None]).reshape(-1, 2))
        corners = corners.reshape(len(c0), n + 1, n + 1, 2)
        hx, hy = np.meshgrid(c, c)
        cells = model((c0[:, None, :] + np.stack([hx.ravel(), hy.ravel()], 1)[None]).reshape(-1, 2))
        cells = cells.reshape(len(c0), n, n, 2)
        d1 = corners[:, 1:, 1:] - corners[:, :-1, :-1]
        d2 = corners[:, 1:, :-1] - corners[:, :-1, 1:]
        area = 0.5 * np.abs(d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0])
        light = (cells * area[..., None]).sum(axis=(1, 2)) / area.sum(axis=(1, 2))[:, None]
        out[sel] = light - model(c0)
    return out.reshape(spec.rows, spec.cols, 2)


# ---------------------------------------------------------------------------------- phase
def phase_curve(residual: np.ndarray, camera_xy: np.ndarray, use: np.ndarray,
                harmonics: int = 2) -> dict[str, Any]:
    """The pixel-phase S-curve of the dot centres from their residuals against the map.

    Each axis c is regressed on ``sin 2πnφ_c, cos 2πnφ_c`` (n = 1 … ``harmonics``), φ_c the
    sub-pixel phase of the measured centre (``x - round(x)``). The RMS of the fitted curve over
    the dots is debiased by the noise (``E|Xβ̂|²/n = |Xβ|²/n + σ² p/n``).

    Returns
    -------
    dict
        ``coef`` (2, 2·harmonics) px, ``se`` (2, 2·harmonics) px, ``rms`` (2,) debiased RMS of
        the curve, px, ``se_rms`` (2,) its noise floor ``σ sqrt(p/n)``, ``detected`` (2,) bool,
        ``n`` dots.
    """
    ok = use & np.isfinite(residual).all(axis=2) & np.isfinite(camera_xy).all(axis=2)
    n = int(ok.sum())
    out: dict[str, Any] = {"coef": [], "se": [], "rms": [], "se_rms": [], "detected": [], "n": n}
    for c in range(2):
        phi = camera_xy[..., c][ok] - np.round(camera_xy[..., c][ok])
        X = np.column_stack([f(2 * math.pi * k * phi) for k in range(1, harmonics + 1)
                             for f in (np.sin, np.cos)])
        r = residual[..., c][ok]
        p = X.shape[1]
        if n <= 4 * p:
            out["coef"].append([math.nan] * p)
            out["se"].append([math.nan] * p)
            out["rms"].append(math.nan)
            out["se_rms"].append(math.nan)
            out["detected"].append(False)
            continue
        beta, *_ = np.linalg.lstsq(X, r, rcond=None)
        s2 = float(((r - X @ beta) ** 2).sum() / (n - p))
        cov = s2 * np.linalg.inv(X.T @ X)
        fit2 = float(np.mean((X @ beta) ** 2))
        floor = s2 * p / n
        out["coef"].append(beta.tolist())
        out["se"].append(np.sqrt(np.diag(cov)).tolist())
        out["rms"].append(math.sqrt(max(fit2 - floor, 0.0)))
        out["se_rms"].append(math.sqrt(floor))
        # chi-square with p dof: fit2 / floor ~ chi2_p / p; 2 SE on its mean (sqrt(2/p)) above 1
        out["detected"].append(bool(fit2 > floor * (1 + DETECT_SE * math.sqrt(2.0 / p))))
    return out


# ---------------------------------------------------------------------------------- noise, model
def difference_noise(residual: np.ndarray, use: np.ndarray, *,
                     box: int = 9) -> tuple[float, np.ndarray, int]:
    """Per-axis 1-σ of the dots' white noise from 4th differences along the rows and columns.

    ``(r[i-2] - 4 r[i-1] + 6 r[i] - 4 r[i+1] + r[i+2]) / √70`` has the noise's variance and
    removes any field that is smooth over five dots (the lens, its residual field, the
    illumination bias; a ripple of 15 pitches to < 1 %).

    Returns
    -------
    sigma : float
        Over the whole grid (RMS of the differences); NaN when fewer than 20.
    local : (rows, cols) ndarray of float64
        The variance around each dot (differences centred within ``box × box`` dots), px²; the
        noise is not uniform (a vignetted corner is noisier).
    count : int
        Number of differences.
    """
    from scipy.ndimage import uniform_filter

    kern = np.array([1.0, -4.0, 6.0, -4.0, 1.0]) / math.sqrt(70.0)
    r = np.where(use[:, :, None], residual, np.nan)
    rows, cols = use.shape
    acc = np.zeros((rows, cols))
    cnt = np.zeros((rows, cols))
    for axis in (0, 1):
        n = r.shape[axis]
        if n < 5:
            continue
        d = sum(kern[t] * np.take(r, np.arange(t, n - 4 + t), axis=axis) for t in range(5))
        d2 = np.where(np.isfinite(d), d**2, 0.0).sum(axis=2)  # both coordinates
        k = np.isfinite(d).all(axis=2) * 2.0
        sl = (slice(2, rows - 2), slice(None)) if axis == 0 else (slice(None), slice(2, cols - 2))
        acc[sl] += d2
        cnt[sl] += k
    m = int(cnt.sum())
    if m < 20:
        return math.nan, np.full((rows, cols), np.nan), m
    sigma = math.sqrt(float(acc.sum() / cnt.sum()))
    num = uniform_filter(acc, box, mode="nearest")
    den = uniform_filter(cnt, box, mode="nearest")
    # a running-sum filter leaves ~1e-17 where the box holds nothing: a count needs >= 1 / box²
    has = den > 0.5 / box**2
    local = np.where(has, np.clip(num, 0.0, None) / np.where(has, den, 1.0), sigma**2)
    return sigma, local, m


def model_gap(model: Any, residual: np.ndarray, use: np.ndarray, noise_var: np.ndarray,
              n_differences: int, *, box: int = 9) -> dict[str, Any]:
    """The model term: leave-one-out residuals of the map's smoother beyond what noise explains.

    For the linear smoother ``S`` (complete grid) the leave-one-out residual is
    ``(r_k - z_k) / (1 - h_kk)`` and its noise-only expectation ``σ² [(I - S)²]_kk / (1 - h_kk)²``
    per axis; the excess, averaged over the dots, is the squared bias of the map at a point it
    did not see. It is *detected* when it exceeds 3 standard errors (of the noise-only mean and of
    σ² itself, whose relative error is ``sqrt(2 · 2.63 / m)``, m the difference count; see
    :func:`difference_noise`). Where detected, its spatial shape is the excess smoothed over
    ``box × box`` dots, scaled to the global mean.

    Returns
    -------
    dict
        ``gap`` (per-axis RMS bias, camera px, 0 when not detected), ``gap_estimate`` (the
        estimate, px², may be negative), ``se`` (px²), ``detected``, ``field`` (rows, cols) px.
    """
    from scipy.ndimage import uniform_filter

    from ..mapping.smoother import grid_smoother

    spec = model.spec
    rows, cols = spec.rows, spec.cols
    sm = grid_smoother(rows, cols, spec.pitch_x, spec.pitch_y, model.order)
    g = sm.gains(model.lam)
    h = sm.Uy2 @ g @ sm.Ux2.T
    var_f = 1.0 - 2.0 * h + sm.Uy2 @ (g**2) @ sm.Ux2.T
    R = residual
    ok = use & np.isfinite(R).all(axis=2)
    one_minus_h2 = np.maximum(1.0 - h, 1e-3) ** 2
    loo2 = (R**2).mean(axis=2) / one_minus_h2
    noise2 = noise_var * var_f / one_minus_h2
    excess = np.where(ok, loo2 - noise2, 0.0)
    n = int(ok.sum())
    est = float(excess[ok].mean()) if n else math.nan
    # standard error: the spread of the per-dot excess over sqrt(n), plus σ²'s own error
    se_mean = float(excess[ok].std(ddof=1) / math.sqrt(max(n, 2))) if n > 1 else math.inf
    # overlapping 4th differences are correlated: Σ_lag ρ² = 1 + 2 (56² + 28² + 8² + 1²) / 70²
    # = 2.63, so σ²'s relative error is sqrt(2 · 2.63 / m)
    m = n_differences
    se_sigma = float(noise2[ok].mean()) * math.sqrt(2.0 * 2.63 / m) if m else math.inf
    se = math.hypot(se_mean, se_sigma)
    detected = bool(n and est > MODEL_DETECT_SE * se)
    fld = np.zeros((rows, cols))
    if detected:
        num = uniform_filter(excess, box, mode="nearest")
        den = uniform_filter(ok.astype(np.float64), box, mode="nearest")
        has = den > 0.5 / box**2  # see difference_noise
        loc = np.clip(np.where(has, num / np.where(has, den, 1.0), 0.0), 0.0, None)
        if loc[ok].mean() > 0:
            loc *= est / loc[ok].mean()
        fld = np.sqrt(loc)
    return {"gap": math.sqrt(est) if detected else 0.0, "gap_estimate": est, "se": se,
            "detected": detected, "field": fld}


# ---------------------------------------------------------------------------------- together
def measure_systematics(
    image: np.ndarray,
    spec: DotGridSpec,
    camera_xy: np.ndarray,
    flux: np.ndarray | None,
    measure: Callable[[np.ndarray], np.ndarray],
    fit: Callable[[np.ndarray, Any], Any],
    *,
    correct: bool = True,
) -> tuple[Any, np.ndarray, Systematics]:
    """Measure the systematic and model terms, optionally correct the gradient bias, refit.

    Parameters
    ----------
    image : (H, W) ndarray
        The capture the dots were measured in.
    spec : DotGridSpec
    camera_xy : (rows, cols, 2) ndarray of float64
        The measured dots ((x, y), not numpy axis order), NaN where not found.
    flux : (rows, cols) ndarray of float64 or None
        The estimator's flux per dot (the detection's ``measurement.flux``).
    measure : callable
        ``image -> (rows, cols, 2) camera (x, y)``: the dots measured in another image as they
        were in this one (:func:`~panelrectify.detection.remeasure`).
    fit : callable
        ``(camera_xy, start) -> SmoothMap``: the map fit (raises on failure); ``start`` is None
        for the first fit, the first fit's map for the refit to the corrected dots.
    correct : bool
        Subtract the estimated gradient bias from the dots before the final fit.

    Returns
    -------
    model, camera_xy, Systematics
        The final map, the dots it was fitted to (corrected or as measured) and the terms.
    """
    from ..errors import PanelRectifyError

    notes: list[str] = []
    rows, cols = spec.rows, spec.cols
    found = np.isfinite(camera_xy).all(axis=2)
    correction = np.zeros((rows, cols, 2))
    summary: dict[str, Any] = {}
    grad_ok = False
    with_gradient = flux is not None and np.asarray(image).ndim == 2
    with ThreadPoolExecutor(max_workers=2) as pool:
        # the gradient response needs no map: computed in another thread while the first fit
        # runs (its kernels release the GIL; BLAS runs on one thread during a fit)
        response = None
        if with_gradient:
            response = pool.submit(gradient_response, image, measure, camera_xy)
        model = fit(camera_xy, None)
        if with_gradient:
            # the irradiance field: the dots' fluxes over the area of their images (|det J| of
            # the first fit), smoother than the flux itself on a strongly distorting lens
            area = np.abs(np.linalg.det(model.jacobian(spec.dot_centers()))).reshape(rows, cols)
            field = log_flux_gradient_panel(
                spec, np.asarray(flux, dtype=np.float64).reshape(rows, cols) / area, found)
            response.exception()  # wait; raised below
    if not with_gradient:
        notes.append("illumination-gradient bias not estimated: the detection has no per-dot "
                     "flux (printed target or colour capture)")
    else:
        try:
            beta = response.result()
        except PanelRectifyError as exc:
            beta = None
            notes.append(f"illumination-gradient bias not estimated: the perturbed capture was "
                         f"not measured ({exc})")
        got = None if beta is None else gradient_bias(spec, beta, field, model, found)
        if got is not None:
            correction[...], summary["gradient"] = got
            summary["gradient"]["corrected"] = bool(correct)
            grad_ok = True
        elif beta is not None:
            notes.append("illumination-gradient bias not estimated: fewer than 20 dots were "
                         "found in the perturbed capture")
    shape = np.where(found[:, :, None], dot_shape_offset(spec, getattr(model, "lens", model)), 0.0)
    summary["dot_shape"] = {"offset_rms_px": float(np.sqrt(np.mean(shape[found] ** 2))),
                            "offset_max_px": float(np.abs(shape[found]).max()) if found.any() else 0.0,
                            "corrected": bool(correct)}
    used_xy = camera_xy - correction - shape if correct else camera_xy
    if correct:
        model = fit(used_xy, model)
    use = model.measured
    src = spec.dot_centers().reshape(rows, cols, 2)
    resid = np.full((rows, cols, 2), np.nan)
    resid[use] = used_xy[use] - model(src[use])
    lens_resid = np.full((rows, cols, 2), np.nan)
    lens_resid[use] = used_xy[use] - model.lens(src[use])
    phase_sig, noise_rel, gap = _residual_terms(model, resid, lens_resid, used_xy, use, summary,
                                                notes)
    grad_sig = np.abs(correction) * (CORRECTION_REL_SIGMA if correct else 1.0)
    sig_sys = np.sqrt(grad_sig**2 + phase_sig[None, None, :] ** 2)
    summary["notes"] = notes
    return model, used_xy, Systematics(correction, bool(correct and grad_ok), sig_sys,
                                       np.asarray(gap["field"]), noise_rel, summary)


def _residual_terms(model: Any, resid: np.ndarray, lens_resid: np.ndarray, used_xy: np.ndarray,
                    use: np.ndarray, summary: dict[str, Any], notes: list[str]
                    ) -> tuple[np.ndarray, np.ndarray | None, dict[str, Any]]:
    """What the final fit's residuals say: the dots' noise (and its relative level per dot), the
    pixel-phase S-curve and the model term; ``(phase 1-σ per axis, noise_rel or None, the model
    gap)``, with their summaries and notes."""
    rows, cols = use.shape
    sig_d, local_var, m = difference_noise(lens_resid, use)
    summary["noise"] = {"difference_sigma_px": sig_d, "differences": m,
                        "sigma_hat_px": float(model.sigma_hat)}
    ph = phase_curve(resid, used_xy, use)
    summary["phase"] = ph
    phase_sig = np.array([v if d else 0.0 for v, d in zip(ph["rms"], ph["detected"])])
    if not any(ph["detected"]):
        notes.append(
            f"pixel-phase S-curve not detected: its RMS is below {DETECT_SE:g} standard errors "
            f"({DETECT_SE * max(ph['se_rms']):.2g} camera px) over {ph['n']} dots, so it is not in "
            f"the systematic part")
    noise_rel = None
    if not math.isfinite(sig_d):
        local_var = np.full((rows, cols), model.sigma_hat**2)
    else:
        noise_rel = local_var / float(local_var[use].mean())
        summary["noise"]["local_sigma_p10_p90_px"] = np.sqrt(
            np.percentile(local_var[use], [10, 90])).tolist()
    gap = model_gap(model, resid, use, local_var, m)
    summary["model"] = {k: v for k, v in gap.items() if k != "field"}
    if not gap["detected"]:
        notes.append(
            f"model term not detected: the leave-one-out residuals exceed the noise by "
            f"{gap['gap_estimate']:.2g} px² per axis, within {MODEL_DETECT_SE:g} standard errors "
            f"({MODEL_DETECT_SE * gap['se']:.2g} px²), so the smoother's bias is below "
            f"{math.sqrt(max(MODEL_DETECT_SE * gap['se'], 0.0)):.2g} camera px and not in the σ map")
    return phase_sig, noise_rel, gap


def sigma_summary(model: Any, *, nodes: int = 64) -> dict[str, dict[str, float]]:
    """RMS, p99 and max of each part of the σ map (panel px, per axis) on a ``nodes``-wide grid
    of panel points inside the dot grid: the figures the calibration's JSON report keeps."""
    from ..stats import error_stats

    spec = model.spec
    x0, y0, x1, y1 = spec.grid_bounds()
    ny = max(2, round(nodes * (y1 - y0) / max(x1 - x0, 1e-9)))
    xs, ys = np.linspace(x0, x1, nodes), np.linspace(y0, y1, ny)
    parts = model.uncertainty_parts(xs, ys)
    out = {}
    for part in ("total", *model.error_terms):
        st = error_stats(parts[part])
        out[part] = {k: st[k] for k in ("rms", "p99", "max")}
    return out
