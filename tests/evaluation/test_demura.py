"""The de-Mura demo's numbers on a tiny rig (the part of `make demo` issue #10 adds)."""

from __future__ import annotations

from panelrectify.evaluation.demura import demura_demo, format_demura


def test_demura_demo_at_scale_0_1():
    r = demura_demo(scale=0.1)
    # the estimator reaches ~1.05-1.1x the photon + read floor of each pixel's total signal
    assert r["ratio"] < 1.3
    assert r["lf_rms"] < 5e-4  # issue #10: LF error <= 0.05 % RMS
    assert r["defects"]["missed"] == 0 and r["defects"]["wrong_kind"] == 0 and r["defects"]["false"] <= 1
    assert r["coverage"] > 0.99
    # de-Mura leaves only the measurement's own noise at low frequency
    assert r["lf_nonuniformity_after"] < 0.2 * r["lf_nonuniformity_before"]
    # the luminance in cd/m² from the simulated set's exposures and flat source: within 0.5 %
    assert r["unit"] == "cd/m^2" and abs(r["absolute_ratio"] - 1) < 5e-3
    text = format_demura(r)
    assert "per-pixel relative error" in text and "defects:" in text and "cd/m^2" in text
