"""The window kernels' thread split (panelrectify.threads): same result as one call, fork-safe."""

from __future__ import annotations

import os
import signal
import sys

import numpy as np
import pytest

from panelrectify.threads import n_parts, split_run


def _rows(a, b, scale):
    # item-major output that depends on the item and on a shared argument
    return np.stack([a * scale, b + np.arange(len(a))], axis=1)


@pytest.mark.parametrize("n", [0, 1, 63, 128, 1000, 1001])
def test_split_equals_one_call(n):
    a = np.random.default_rng(n).random(n)
    b = np.arange(n, dtype=np.float64)
    whole = _rows(a, b, 2.5)
    got = split_run(_rows, n, (a, b, 2.5), (0, 1), min_items=16)
    if n >= 32 and n_parts() > 1:
        # the parts' local aranges restart: a split really happened and was stitched in order
        assert not np.array_equal(got[:, 1], whole[:, 1])
        np.testing.assert_array_equal(got[:, 0], whole[:, 0])
    else:
        np.testing.assert_array_equal(got, whole)


@pytest.mark.skipif(not hasattr(os, "fork") or sys.platform == "darwin", reason="fork only")
def test_forked_child_gets_its_own_pool():
    a = np.arange(1000.0)
    split_run(_rows, 1000, (a, a, 1.0), (0, 1))  # the parent's pool exists now
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        signal.alarm(20)  # a child waiting on the parent's dead threads is killed, not hung
        ok = split_run(_rows, 1000, (a, a, 3.0), (0, 1))[:, 0].sum() == 3 * a.sum()
        os._exit(0 if ok else 1)
    _, status = os.waitpid(pid, 0)
    assert os.WEXITSTATUS(status) == 0


def _pair(a, scale):
    # a kernel with two item-major outputs
    return a * scale, np.stack([a, a + 1.0], axis=1)


def test_split_concatenates_each_output_of_a_tuple():
    a = np.random.default_rng(7).random(1000)
    x, y = split_run(_pair, len(a), (a, 2.0), (0,), min_items=16)
    wx, wy = _pair(a, 2.0)
    np.testing.assert_array_equal(x, wx)
    np.testing.assert_array_equal(y, wy)
