"""The de-Mura part of ``panelrectify demo``: simulate, calibrate, measure, score, correct.

A reduced rig (``scale`` 0.25 by default, a few seconds): the S = 3 sparse captures, darks and
flats of a panel with mura and defects; the calibration from its dot capture; the measurement;
its per-pixel and low-frequency error against the truth, the defects found, and the panel's
non-uniformity before and after the per-pixel de-Mura gains ``median / luminance``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["demura_demo", "format_demura"]


def demura_demo(*, lens: str = "paper", scale: float = 0.25, S: int = 3, seed: int = 0,
                log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run the de-Mura demo; returns every number (JSON-able)."""
    from ..calibrate.calibration import Calibration
    from ..simulate import preset_rig
    from ..simulate.frames import simulate_measurement_set
    from ..measure.frames import prepare
    from ..measure.photometry import Exposures
    from ..measure.run import measure_arrays
    from .truth import score, signal_floor

    say = log or (lambda s: None)
    t0 = time.perf_counter()
    rig = preset_rig(lens, scale=scale)
    ms = simulate_measurement_set(rig, S=S, n_dark=2, n_flat=4, seed=seed)
    t_sim = time.perf_counter() - t0
    say(f"de-Mura: simulated {S * S} sparse captures, 2 darks, 4 flats ({t_sim:.1f} s)")
    calib = Calibration.from_capture(ms.dots.image, ms.spec)
    caps = [c.image for c in ms.captures]
    darks = [d.image for d in ms.darks]
    flats = [f.image for f in ms.flats]
    t1 = time.perf_counter()
    ex = Exposures(exposure=ms.info["exposure_ms"], flat_exposure=ms.info["flat_exposure_ms"],
                   flat_luminance=ms.info["flat_luminance_cd_m2"])
    out = measure_arrays(calib, caps, darks, flats, S=S, exposures=ex,
                         flat_darks=[d.image for d in ms.flat_darks] or None)
    t_meas = time.perf_counter() - t1
    _, noise = prepare(caps, darks, flats, S=S, camera_shape=calib.camera_shape)
    in_view = calib.compact_map().spans.mask()
    floor = signal_floor(out.flux, calib, noise)
    res = score(out.luminance, ms.truth, out.defects, in_view=in_view, floor=floor)
    meas = out.luminance.astype(np.float64)
    ok = np.isfinite(meas)
    gain = np.where(ok, np.median(meas[ok]) / np.where(ok, meas, 1.0), np.nan)
    lum = ms.truth.luminance
    bad = np.zeros(lum.shape, bool)
    bad[ms.truth.defect_xy[:, 1], ms.truth.defect_xy[:, 0]] = True
    sel = ok & ~bad
    before = float(np.std(lum[sel] / np.mean(lum[sel])))
    after_v = lum[sel] * gain[sel]
    after = float(np.std(after_v / np.mean(after_v)))
    from .truth import low_frequency

    def lf_std(v: np.ndarray) -> float:
        m = np.where(sel, v, np.nan)
        m = m / np.nanmean(m) - 1.0
        return float(np.sqrt(np.nanmean(low_frequency(m) ** 2)))

    res.update(lf_nonuniformity_before=lf_std(lum), lf_nonuniformity_after=lf_std(lum * gain))
    res.update(absolute_ratio=float(np.median(meas[sel] / ms.luminance_cd_m2()[sel])),
               unit=out.report["unit"], area=out.report["photometry"]["area_px2_per_panel_px"])
    res.update(lens=lens, scale=scale, S=S, panel_shape=list(lum.shape), estimator=out.report["estimator"],
               nonuniformity_before=before, nonuniformity_after=after, time_simulate_s=t_sim,
               time_measure_s=t_meas, time_total_s=time.perf_counter() - t0)
    return res


def format_demura(r: dict[str, Any]) -> str:
    d = r["defects"]
    h, w = r["panel_shape"]
    lines = [
        f"De-Mura on the simulated rig ({r['lens']}, scale {r['scale']:g}: {w}x{h} panel, S = {r['S']}; "
        f"estimator: {r['estimator']})",
        f"  per-pixel relative error vs truth: RMS {100 * r['rel_rms']:.2f} %, p99 {100 * r['rel_p99']:.2f} % "
        f"(photon + read noise floor RMS {100 * r['floor_rms']:.2f} %, ratio {r['ratio']:.2f})",
        f"  low-frequency error (31x31 mean): RMS {100 * r['lf_rms']:.3f} %; coverage "
        f"{100 * r['coverage']:.2f} % of {r['in_view']} pixels in view",
        f"  luminance in {r['unit']}: measured / true {r['absolute_ratio']:.4f} (median), the "
        f"pixels' images {r['area']['min']:.3f}-{r['area']['max']:.3f} camera px^2 divided out",
        f"  defects: {d['found']} of {d['true']} found, {d['right_kind']} with the right kind, "
        f"{d['false']} false",
        f"  panel non-uniformity (std / mean): {100 * r['nonuniformity_before']:.2f} % before, "
        f"{100 * r['nonuniformity_after']:.2f} % after the per-pixel de-Mura gains; at low frequency "
        f"(31x31 mean) {100 * r['lf_nonuniformity_before']:.3f} % before, "
        f"{100 * r['lf_nonuniformity_after']:.3f} % after",
        f"  ({r['time_total_s']:.1f} s, of which measure {r['time_measure_s']:.1f} s)",
    ]
    return "\n".join(lines)
