"""Frames of a luminance measurement: loading, checking, dark/flat correction and the noise model.

:func:`prepare` turns raw captures, darks and flats into dark-subtracted, flat-divided float32
frames plus the :class:`~panelrectify.measure.noise.NoiseModel` the estimator weights them with;
:func:`estimate_noise` is its photon-transfer step (gain from flat pairs, read noise from dark
pairs). Every bad input of a measurement is refused here, before anything is computed or written:
the wrong number of captures for ``S``, frames of another size or camera, NaN pixels, a flat with
zeros or saturation, darks brighter than the captures.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..errors import InvalidInputError
from ..io import CAPTURE_DTYPES, check_image, check_same_dtype, check_sparse_step

from .noise import NoiseModel

__all__ = ["NoiseModel", "load_frames", "average", "normalised_flat", "estimate_noise", "prepare",
           "prepare_frames", "check_counts",
           "saturation_level", "hot_pixel_mask", "MAX_SATURATED_SHARE"]

_TILE = 32


def load_frames(paths: Sequence[str | os.PathLike[str]], *, camera_shape: tuple[int, int],
                what: str = "frame") -> list[np.ndarray]:
    """Read mono frames, checking every header first (size, before any pixel is decoded).

    Every frame must have ``camera_shape`` (the calibration's). Raises
    :class:`InvalidInputError` naming the file: missing, undecodable, colour, another size, NaN.
    """
    from ..io import check_capture_header, read_capture

    paths = list(paths)
    if not paths:
        raise InvalidInputError(f"no {what} files given")
    for p in paths:
        check_capture_header(p, camera_shape)
    return [read_capture(p, camera_shape=tuple(camera_shape)) for p in paths]


def saturation_level(frames: Sequence[np.ndarray]) -> float:
    """The clip level of the data: 255 for uint8; 4095 for uint16 holding 12-bit data (max ≤ 4095),
    else 65535; for float32 the largest value seen is not a clip, so ``inf``."""
    a = frames[0]
    if a.dtype == np.uint8:
        return 255.0
    if a.dtype == np.uint16:
        return 4095.0 if max(int(f.max()) for f in frames) <= 4095 else 65535.0
    return float("inf")


def average(frames: Sequence[np.ndarray]) -> np.ndarray:
    """Mean of equally shaped frames, float32 (accumulated in float64)."""
    from ._frame_kernels import mean_of

    frames = list(frames)
    if len(frames) == 1:
        return np.asarray(frames[0], np.float32).copy()
    out = np.empty(frames[0].shape, np.float32)
    mean_of(np.stack(frames), out)
    return out


def hot_pixel_mask(dark: np.ndarray, *, k: float = 12.0) -> np.ndarray:
    """Pixels of the (averaged) dark above its median by ``k`` robust σ (MAD): hot pixels."""
    sub = dark[::3, ::3]  # the median and MAD of a regular subsample: the same to < 0.1 DN, 9× cheaper
    med = float(np.median(sub))
    mad = float(np.median(np.abs(sub - med))) * 1.4826
    return dark > med + k * max(mad, 0.5)


def normalised_flat(flat: np.ndarray, dark: np.ndarray, *, view: np.ndarray | None = None,
                    name: str = "flat", hot: np.ndarray | None = None) -> np.ndarray:
    """``(flat − dark) / mean`` over ``view`` (default the whole frame), float32, mean 1 in view.

    Raises :class:`InvalidInputError` if the flat is at or below the dark level anywhere in view
    (zeros: a flat that does not fill the view, or a dead source; where those pixels are all hot
    pixels of the darks (``hot``), darks of a longer exposure than the flats').
    """
    f = flat.astype(np.float32) - dark
    sel = np.ones(f.shape, bool) if view is None else view
    m = float(f[sel].mean()) if sel.any() else 0.0
    if not m > 0:
        raise InvalidInputError(
            f"{name} is not brighter than the darks on average (mean {m:.1f} DN above dark); is the "
            f"source on and the lens uncapped?"
        )
    fn = f / np.float32(m)
    low = sel & (fn < 0.02)
    if low.any() and hot is not None and hot[low].all():
        ys, xs = np.nonzero(low)
        raise InvalidInputError(
            f"{name} is at or below the darks at {len(xs)} hot pixel(s) of the darks (first at "
            f"camera x={xs[0]}, y={ys[0]}): the darks hold more dark signal than the flats, i.e. a "
            f"longer exposure; give darks taken at the flats' exposure (--flat-dark)"
        )
    if low.any():
        ys, xs = np.nonzero(low)
        raise InvalidInputError(
            f"{name} has {len(xs)} pixel(s) at or near zero after dark subtraction (first at camera "
            f"x={xs[0]}, y={ys[0]}); the flat source must fill the whole view: use a diffuser or an "
            f"integrating sphere covering the lens"
        )
    return fn


def _pair_tile_stats(a: np.ndarray, b: np.ndarray, dark: np.ndarray, mask: np.ndarray,
                     t: int = _TILE) -> tuple[np.ndarray, np.ndarray]:
    """Per ``t × t`` tile of a flat pair, in one pass: the mean of ``(a + b)/2 − dark`` and the
    variance of ``a − b``; tiles holding any pixel outside ``mask`` are dropped."""
    from ._frame_kernels import pair_tile_stats

    nty, ntx = a.shape[0] // t, a.shape[1] // t
    mean, var, ok = np.empty((nty, ntx)), np.empty((nty, ntx)), np.empty((nty, ntx), bool)
    pair_tile_stats(a, b, np.ascontiguousarray(dark, np.float32), mask, t, mean, var, ok)
    return mean[ok], var[ok]


def estimate_noise(darks: Sequence[np.ndarray], flats: Sequence[np.ndarray], *,
                   dark: np.ndarray | None = None, hot: np.ndarray | None = None) -> NoiseModel:
    """The camera's gain (DN/e⁻) and read noise (DN) by photon transfer, without the flat field.

    Read noise: half the variance of the difference of two darks (the effective noise at zero
    signal: read noise, the dark signal's shot noise and quantisation), or with one dark its
    robust (MAD) spatial spread. Gain: for each ``32 × 32`` tile of each flat pair,
    ``(var(f₁ − f₂)/2 − read²) / (mean(f₁ + f₂)/2 − dark)``, the median over tiles; pairs remove
    PRNU and vignetting, which are the same in both. Hot pixels (of the darks) and saturated
    pixels are left out.

    Raises
    ------
    InvalidInputError
        Fewer than 2 flats (no pair to take photon transfer from).
    """
    if len(flats) < 2:
        raise InvalidInputError(
            f"estimating the camera gain needs at least 2 flat frames (photon transfer from their "
            f"difference), got {len(flats)}; give another --flat"
        )
    d_avg = average(darks) if dark is None else dark
    hot = hot_pixel_mask(d_avg) if hot is None else hot
    sat = saturation_level(list(flats))
    good = ~hot
    if len(darks) >= 2:
        r2 = []
        for a, b in zip(darks[0::2], darks[1::2]):
            diff = a.astype(np.float32) - b.astype(np.float32)
            r2.append(float(np.var(diff[good], ddof=1)) / 2)
        read2 = float(np.mean(r2))
    else:
        d = darks[0].astype(np.float32)[good]
        read2 = (float(np.median(np.abs(d - np.median(d)))) * 1.4826) ** 2
    gains, weights = [], []
    for a, b in zip(flats[0::2], flats[1::2]):
        mean_sig, var = _pair_tile_stats(a, b, d_avg, good & (a < sat) & (b < sat))
        keep = mean_sig > 10 * np.sqrt(max(read2, 1e-6))
        g = (var[keep] / 2 - read2) / mean_sig[keep]
        gains.append(g)
        weights.append(mean_sig[keep])
    g_all = np.concatenate(gains)
    if len(g_all) == 0:
        raise InvalidInputError("the flat frames are too dark to estimate the gain; expose them longer")
    gain = float(np.median(g_all))
    if not gain > 0:
        raise InvalidInputError(
            f"the flat frames give no photon noise (gain estimate {gain:.3g} DN/e-); are they two "
            f"copies of one file?"
        )
    return NoiseModel(gain=gain, read_dn=float(np.sqrt(max(read2, 0.0))))


def prepare(captures: Sequence[np.ndarray], darks: Sequence[np.ndarray], flats: Sequence[np.ndarray],
            **kw: Any) -> tuple[list[np.ndarray], NoiseModel]:
    """``(corrected frames, NoiseModel)``: :func:`prepare_frames` without its ``info`` (the shared API)."""
    corrected, noise, _ = prepare_frames(captures, darks, flats, **kw)
    return corrected, noise


def check_counts(S: int | None, n_captures: int, n_darks: int) -> None:
    """Refuse a sparse step outside 2..16, a number of captures that is not ``S²`` (one without
    ``S``: full field) and no darks, naming what to give (before any frame is read or used)."""
    if S is not None:
        check_sparse_step(S)
        if n_captures != S * S:
            raise InvalidInputError(
                f"--sparse {S} needs exactly {S * S} captures, in the order of sparse.json "
                f"(sparse-{S}-0-0 … sparse-{S}-{S - 1}-{S - 1}), got {n_captures}"
            )
    elif n_captures != 1:
        raise InvalidInputError(
            f"without --sparse, measure takes one full-field capture, got {n_captures}; for "
            f"interleaved sparse captures give --sparse S"
        )
    if not n_darks:
        raise InvalidInputError("no dark frames given; take at least one with the lens capped (--dark)")


#: At most this share of a capture's camera pixels in view may be clipped (stuck pixels' cores,
#: a bright defect); more refuses the measurement (an exposure too long). Five pixels stuck at 10x
#: clip about 25 camera px of a full-size frame (0.0002 %).
MAX_SATURATED_SHARE = 0.001

#: A sparse capture's unlit background — its 2nd percentile of capture − dark (a sparse frame
#: leaves a few % of its camera pixels unlit at S = 3) — may lie this many read-noise σ below 0
#: (about 1.1–2.5 σ with the right darks: noise only, less where the percentile meets light).
DARK_BACKGROUND_SIGMA = 4.0
DARK_BACKGROUND_PERCENTILE = 2.0


def check_dark_background(captures: Sequence[np.ndarray], dark: np.ndarray, sel: np.ndarray, read_dn: float,
                          name: Callable[[str, int], str]) -> None:
    """Refuse darks brighter than a sparse capture's unlit background: its 2nd percentile of
    capture − dark (every 4th pixel in view, hot pixels left out) under −4 σ of the read noise."""
    sub = sel[::4, ::4]
    d = dark[::4, ::4][sub]
    for k, c in enumerate(captures):
        p = float(np.percentile(c[::4, ::4][sub].astype(np.float32) - d, DARK_BACKGROUND_PERCENTILE))
        if p < -DARK_BACKGROUND_SIGMA * max(read_dn, 0.5):
            raise InvalidInputError(
                f"the darks are brighter than the unlit background of {name('captures', k)} (its "
                f"2nd percentile of capture - dark is {p:.1f} DN, read noise {read_dn:.2f} DN); were "
                f"the darks taken with the lens capped, at the captures' exposure and gain?")


def check_distinct(roles: Sequence[tuple[str, Sequence[np.ndarray]]], name: Callable[[str, int], str]) -> None:
    """Refuse two frames of one role that are the same frame (a file given twice, a copy)."""
    for role, frames in roles:
        _distinct(list(frames), role, name)


def _distinct(frames: Sequence[np.ndarray], role: str, name: Callable[[str, int], str]) -> None:
    seen: dict[bytes, int] = {}
    for k, a in enumerate(frames):
        key = a[:: max(1, a.shape[0] // 64), :: max(1, a.shape[1] // 64)].tobytes()
        j = seen.get(key)
        if j is not None and np.array_equal(frames[j], a):
            raise InvalidInputError(
                f"{name(role, j)} and {name(role, k)} are the same frame; give distinct {role}"
                f" (each one an exposure of its own)")
        seen[key] = k


#: A flat's pixel-to-pixel variation (median |difference of horizontal neighbours| over its median
#: level) may be at most this (a flat of a uniform source: 1.4 % on the simulator; a dot capture
#: 600 %, a sparse frame 30–70 %).
FLAT_MAX_ROUGHNESS = 0.10
#: A flat's 1st percentile over its median level must be at least this: the source fills the view
#: (0.68 at the 5th percentile under the simulator's vignetting; a panel's image leaves the frame
#: around it dark: about 0).
FLAT_MIN_FILL = 0.05


def check_flats(flats: Sequence[np.ndarray], dark: np.ndarray, name: Callable[[str, int], str]) -> None:
    """Refuse a flat that is not the image of a uniform source filling the view: too rough (a dot
    capture, a sparse frame) or dark around (the panel itself), and flats that are not alike
    (:func:`check_flats_alike`). Every 4th pixel, dark subtracted."""
    d = dark[::4, ::4].astype(np.float32)
    subsampled = []
    for k, f in enumerate(flats):
        g = f[::4, ::4].astype(np.float32) - d
        subsampled.append(g)
        level = float(np.median(g))
        rough = float(np.median(np.abs(np.diff(g, axis=1)))) / level if level > 0 else np.inf
        if rough > FLAT_MAX_ROUGHNESS:
            raise InvalidInputError(
                f"{name('flats', k)} is not flat: its pixels differ from their neighbours by "
                f"{100 * rough:.0f} % of its level (a flat of a uniform source: a few %); is it a dot "
                f"or sparse capture? take the flats of a uniform source (sphere, diffuser) filling the view")
        fill = float(np.percentile(g, 1)) / level
        if fill < FLAT_MIN_FILL:
            raise InvalidInputError(
                f"{name('flats', k)} does not fill the view: its darkest 1 % of pixels are at "
                f"{100 * fill:.1f} % of its level; is it an image of the panel? a flat is a uniform source "
                f"(sphere, diffuser) that fills the whole view")
    check_flats_alike(subsampled, name)


#: Each flat's shape (its 32 × 32 camera px block means over its median level) may differ from
#: the flats' median shape by at most this (99.5th percentile of |ratio − 1| over the blocks the
#: source lights): flats of one source agree to their noise (0.5–0.7 % on the simulator's flats at
#: 70 % of the well); a flat of another source, lens or setting differs in its fall-off (one
#: tilted ±5 % across the view among four: 5.6 %; among two each is half of it off the median).
FLAT_MAX_MISMATCH = 0.03


def check_flats_alike(subsampled: Sequence[np.ndarray], name: Callable[[str, int], str]) -> None:
    """Refuse flats that are not alike: one whose shape differs from the others' median by more
    than ``FLAT_MAX_MISMATCH``. ``subsampled``: every 4th pixel of each flat, dark subtracted (as
    :func:`check_flats` reads them); 8 × 8 blocks of those."""
    if len(subsampled) < 2:
        return
    B = 8
    shapes = []
    for g in subsampled:
        h, w = g.shape[0] // B * B, g.shape[1] // B * B
        b = g[:h, :w].reshape(h // B, B, w // B, B).mean(axis=(1, 3))
        shapes.append(b / max(float(np.median(b)), 1e-6))
    ref = np.median(np.stack(shapes), axis=0)
    lit = ref > 0.2
    if lit.sum() < 16:
        return
    dev = [float(np.percentile(np.abs(sh[lit] / ref[lit] - 1.0), 99.5)) for sh in shapes]
    k = int(np.argmax(dev))
    if dev[k] > FLAT_MAX_MISMATCH:
        who = (f"{name('flats', 0)} and {name('flats', 1)} differ" if len(subsampled) == 2 else
               f"{name('flats', k)} differs from the other flats")
        raise InvalidInputError(
            f"{who} in shape by up to {100 * dev[k]:.1f} % over the view (flats of one uniform source "
            f"agree within {100 * FLAT_MAX_MISMATCH:g} %): is one of another source, lens setting or "
            f"camera position? take every flat of the same source with the same lens settings")


def frame_namer(names: dict[str, Sequence[str]] | None) -> Callable[[str, int], str]:
    """``name(role, k)``: frame ``k`` of ``role`` (``"captures"``, ``"darks"``, ...) as the
    messages name it: its file name where ``names`` has one, else e.g. ``"capture 3"``."""
    names = names or {}

    def name(role: str, k: int) -> str:
        lst = names.get(role)
        return repr(str(lst[k])) if lst is not None and k < len(lst) else f"{role[:-1]} {k}"

    return name


def check_frame_set(roles: Sequence[tuple[str, Sequence[Any]]], camera_shape: tuple[int, int] | None,
                    name: Callable[[str, int], str]) -> tuple[int, int]:
    """The one frame check of a measurement: every frame of every role mono, of one size (the
    calibration's camera size if given), of one dtype in :data:`~panelrectify.io.CAPTURE_DTYPES`,
    finite; ``name(role, k)`` names a frame in the messages. Returns the frames' ``(H, W)``."""
    shape = tuple(camera_shape) if camera_shape is not None else None
    dtypes = []
    for role, lst in roles:
        for k, a in enumerate(lst):
            check_image(a, name=name(role, k), dtypes=CAPTURE_DTYPES, shape=shape)
            if shape is None:
                shape = a.shape
            dtypes.append((name(role, k), a.dtype))
    check_same_dtype(dtypes, what="frames")  # names the odd frame, not the first of the others
    return shape


def prepare_frames(
    captures: Sequence[np.ndarray],
    darks: Sequence[np.ndarray],
    flats: Sequence[np.ndarray],
    *,
    S: int | None = None,
    camera_shape: tuple[int, int] | None = None,
    view: np.ndarray | None = None,
    names: dict[str, Sequence[str]] | None = None,
    flat_darks: Sequence[np.ndarray] | None = None,
    clipped_out: list[np.ndarray] | None = None,
) -> tuple[list[np.ndarray], NoiseModel, dict[str, Any]]:
    """Check and correct a measurement's frames: ``(corrected, noise, info)``.

    ``corrected[k] = (captures[k] − mean(darks)) / flat`` float32, ``flat`` the normalised flat
    (``mean(flats) − mean(flat_darks)``, default ``darks``, over its mean over ``view``, default
    the whole frame); ``noise`` carries that ``flat``; ``info`` the counts (hot pixels,
    saturation level, levels in DN: ``flat_mean_dn`` is the level the flat was normalised by) for
    the report.

    Parameters
    ----------
    captures : sequence of (H, W) arrays
        ``S²`` sparse captures in the order of ``sparse.json`` (row-major (dy, dx)), or one
        full-field capture when ``S`` is None.
    darks, flats : sequences of (H, W) arrays
        Lens-capped frames at the captures' exposure; frames of a uniform source filling the view.
    camera_shape : (H, W), optional
        The calibration's camera size; every frame must have it.
    names : dict, optional
        File names per role (``"captures"``, ``"darks"``, ``"flats"``) for the messages.
    clipped_out : list, optional
        Gets, per capture, the flat indices of its clipped camera pixels (at the saturation level,
        hot pixels of the darks excepted).

    Raises
    ------
    InvalidInputError
        Wrong number of captures for ``S``; frames of another size, dtype or bit depth; NaN or
        inf pixels; a flat with zeros or saturated pixels; darks brighter than a capture; a capture
        with more than :data:`MAX_SATURATED_SHARE` of its camera pixels in view clipped.
    """
    nm = frame_namer(names)

    captures, darks, flats = list(captures), list(darks), list(flats)
    fdarks = None if flat_darks is None else list(flat_darks)
    check_counts(S, len(captures), len(darks))
    if not flats:
        raise InvalidInputError("no flat frames given; take at least two of a uniform source (--flat)")
    roles = (("captures", captures), ("darks", darks), ("flats", flats), ("flat_darks", fdarks or []))
    shape = check_frame_set(roles, camera_shape, nm)
    check_distinct(roles, nm)
    sat = saturation_level(captures + flats)  # the darks' own level does not clip the signal
    dark = average(darks)
    hot = hot_pixel_mask(dark)
    for k, f in enumerate(flats):
        nsat = int(((f >= sat) & ~hot).sum())
        if nsat:
            raise InvalidInputError(
                f"flat {nm('flats', k)} has {nsat} saturated pixel(s) (>= {sat:g} DN); lower the "
                f"source's brightness or the exposure so that the brightest pixel stays below the clip"
            )
        if (f == 0).any():
            ys, xs = np.nonzero(f == 0)
            raise InvalidInputError(
                f"flat {nm('flats', k)} has {len(xs)} pixel(s) at 0 DN (first at camera x={xs[0]}, "
                f"y={ys[0]}); the flat source must fill the whole view"
            )
    sel = np.ones(shape, bool) if view is None else view
    dark_mean = float(dark[sel].mean())
    clipped = [] if clipped_out is None else clipped_out
    n_sel = max(int(sel.sum()), 1)
    hot_flat = hot.ravel()
    from ._frame_kernels import corrected as correct, view_sum_and_clipped

    for k, c in enumerate(captures):
        total, n_clip = view_sum_and_clipped(c, sel, hot, float(sat))  # one pass, no copies
        cm = float(total) / n_sel
        if dark_mean >= cm:
            raise InvalidInputError(
                f"the darks (mean {dark_mean:.1f} DN) are brighter than capture {nm('captures', k)} "
                f"(mean {cm:.1f} DN); were the darks taken with the lens capped, at the captures' "
                f"exposure and gain?"
            )
        clip = np.flatnonzero(c >= sat) if n_clip else np.zeros(0, np.int64)
        clip = clip[~hot_flat[clip]]
        n_view = n_sel
        if len(clip) > MAX_SATURATED_SHARE * n_view:
            raise InvalidInputError(
                f"capture {nm('captures', k)} has {len(clip)} saturated pixel(s) (>= {sat:g} DN), "
                f"{100 * len(clip) / n_view:.2g} % of the camera pixels in view (at most "
                f"{100 * MAX_SATURATED_SHARE:g} % are measured around); lower the exposure or the pattern's --level"
            )
        clipped.append(clip)
    flat_avg = average(flats)
    fdark = dark if fdarks is None else average(fdarks)
    check_flats(flats, fdark, nm)
    flat = normalised_flat(flat_avg, fdark, view=sel, name="the mean of the flats",
                           hot=hot if fdarks is None else hot_pixel_mask(fdark))
    nm0 = estimate_noise(darks, flats, dark=fdark, hot=hot)
    if S is not None:
        check_dark_background(captures, dark, sel & ~hot, nm0.read_dn, nm)
    noise = NoiseModel(gain=nm0.gain, read_dn=nm0.read_dn, flat=flat)
    inv = (np.float32(1.0) / flat).astype(np.float32)
    corrected = []
    for c in captures:  # (capture − dark) / flat in one float32 buffer per capture
        out = np.empty(c.shape, np.float32)
        correct(c, dark, inv, out)
        corrected.append(out)
    info = {
        "n_captures": len(captures), "n_darks": len(darks), "n_flats": len(flats),
        "saturation_dn": sat, "dark_mean_dn": dark_mean, "hot_pixels": int(hot.sum()),
        "flat_mean_dn": float((flat_avg - fdark)[sel].mean()), "n_flat_darks": len(fdarks or []),
        "flat_min_rel": float(flat[sel].min()), "flat_max_rel": float(flat[sel].max()),
        "saturated_pixels": [int(len(c)) for c in clipped], "max_saturated_share": MAX_SATURATED_SHARE,
    }
    return corrected, noise, info
