"""occbench.datasets.formats: SSCNet .bin codec, MonoScene block downsampling, bit-rotated depth values."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from datasets_fixtures import REAL_NYU_BIN, random_raw_labels
from occbench.datasets import formats
from occbench.datasets.formats import (SSCNET_GRID, decode_depth_png_values, decode_sscnet_bin,
                                       decode_sscnet_bin_mapped, downsample_labels, encode_depth_png_values,
                                       encode_sscnet_bin)
from occbench.errors import DataError
from occbench.labels import nyu36_to_11_table
from reference_data import reference_file

_BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_prepare.py"
_spec = importlib.util.spec_from_file_location("bench_prepare", _BENCH)
assert _spec is not None and _spec.loader is not None
bench_prepare = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_prepare)
reference = bench_prepare.downsample_labels_reference


# ------------------------------------------------------------------------------------------------ .bin
def test_bin_roundtrip_and_layout() -> None:
    labels = random_raw_labels(1)
    origin = np.array([-1.5, 0.25, -0.05], np.float32)
    pose = np.arange(16, dtype=np.float32).reshape(4, 4)
    data = encode_sscnet_bin(origin, pose, labels)
    # layout: float32[3], float32[16] row-major, then uint32 (value, count) pairs
    assert np.array_equal(np.frombuffer(data[:12], "<f4"), origin)
    assert np.array_equal(np.frombuffer(data[12:76], "<f4").reshape(4, 4), pose)
    runs = np.frombuffer(data[76:], "<u4").reshape(-1, 2)
    assert runs[:, 1].sum() == 240 * 144 * 240
    assert np.all(runs[1:, 0] != runs[:-1, 0]), "runs must be maximal"
    o2, p2, l2 = decode_sscnet_bin(data, "x.bin")
    assert o2.dtype == np.float32 and p2.dtype == np.float32 and l2.dtype == np.uint8
    assert np.array_equal(o2, origin) and np.array_equal(p2, pose) and np.array_equal(l2, labels)
    assert l2.shape == SSCNET_GRID


def test_bin_mapped_equals_map_after_decode() -> None:
    labels = random_raw_labels(2)
    data = encode_sscnet_bin(np.zeros(3), np.eye(4), labels)
    table = nyu36_to_11_table()
    assert np.array_equal(decode_sscnet_bin_mapped(data, "x", table)[2], table[labels])


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d[:40], "truncated"),
    (lambda d: d + b"\x00\x00\x00\x00", "not whole"),
    (lambda d: d[:-8], "add up to"),
    (lambda d: d + np.array([3, 5], "<u4").tobytes(), "add up to"),
])
def test_bin_malformed_is_a_clear_error(mutate, message) -> None:
    data = encode_sscnet_bin(np.zeros(3), np.eye(4), random_raw_labels(3))
    with pytest.raises(DataError, match=message) as info:
        decode_sscnet_bin(mutate(data), "/data/NYU0001_0000.bin")
    assert "/data/NYU0001_0000.bin" in str(info.value)


def test_bin_value_over_255_rejected() -> None:
    header = np.zeros(19, "<f4").tobytes()
    runs = np.array([[300, 240 * 144 * 240]], "<u4").tobytes()
    with pytest.raises(DataError, match="does not fit"):
        decode_sscnet_bin(header + runs, "bad.bin")


@pytest.mark.golden
def test_real_nyu_bin_facts() -> None:
    data = reference_file(REAL_NYU_BIN).read_bytes()
    assert len(data) == 692_028
    origin, pose, labels = decode_sscnet_bin(data, str(REAL_NYU_BIN))
    assert (len(data) - 76) // 8 == 86_494
    np.testing.assert_allclose(origin, [-1.545918, 0.8907361, -0.05], rtol=0, atol=1e-6)
    np.testing.assert_allclose(pose, [[0.96699458, 0.042662762, 0.25120059, 0],
                                      [-0.25147417, 0.0010867463, 0.96786356, 0],
                                      [0.04101868, -0.99908894, 0.011779292, 1.1794727],
                                      [0, 0, 0, 1]], rtol=0, atol=1e-7)
    # re-encoding gives the same bytes: the writer produces maximal runs as SSCNet's does
    assert encode_sscnet_bin(origin, pose, labels) == data
    t4 = downsample_labels(nyu36_to_11_table()[labels], 4)
    counts = dict(zip(*[c.tolist() for c in np.unique(t4, return_counts=True)]))
    assert counts == {0: 21113, 1: 478, 2: 403, 3: 1308, 5: 555, 8: 57, 10: 2329, 11: 1210, 255: 102147}


# -------------------------------------------------------------------------------------------- downsample
def _structured(seed: int, shape: tuple[int, int, int], values: list[int]) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = rng.dirichlet(np.full(len(values), 0.4))
    vol = rng.choice(np.array(values, np.uint8), size=shape, p=p)
    # add some uniform slabs so both the uniform-row and the mixed paths run
    vol[: shape[0] // 2, :, : shape[2] // 4] = values[rng.integers(len(values))]
    return vol


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("ds", [2, 4, 8, 16])
def test_downsample_matches_reference_loop(seed: int, ds: int) -> None:
    vol = _structured(seed, (32, 16, 48), [0, 255, 1, 2, 3, 7, 11, 200])
    expected = reference(vol, ds)
    assert np.array_equal(downsample_labels(vol, ds), expected)
    assert np.array_equal(formats._downsample_labels_numpy(vol, ds), expected)


def _block(counts: dict[int, int], ds: int = 4) -> np.ndarray:
    flat = np.concatenate([np.full(n, v, np.uint8) for v, n in counts.items()])
    assert flat.size == ds**3
    return flat.reshape(ds, ds, ds)


@pytest.mark.parametrize("counts, expected", [
    ({0: 61, 3: 3}, 0),              # 61 > 0.95*64 = 60.8: empty-like, n0 > n255
    ({0: 60, 3: 4}, 3),              # 60 is not > 60.8: the semantic mode wins
    ({0: 31, 255: 31, 5: 2}, 255),   # empty-like and n0 == n255: tie goes to 255
    ({0: 32, 255: 30, 5: 2}, 0),
    ({255: 62, 0: 1, 5: 1}, 255),
    ({0: 20, 4: 22, 2: 22}, 2),      # tie between classes -> smallest id
    ({4: 10, 9: 10, 255: 44}, 4),
    ({11: 64}, 11),
])
def test_downsample_rule_edge_cases(counts: dict[int, int], expected: int) -> None:
    block = _block(counts)
    # shuffle so the rule does not depend on the order inside the block
    rng = np.random.default_rng(0)
    shuffled = rng.permutation(block.reshape(-1)).reshape(block.shape)
    for b in (block, shuffled):
        assert downsample_labels(b, 4)[0, 0, 0] == expected
        assert formats._downsample_labels_numpy(b, 4)[0, 0, 0] == expected
        assert reference(b, 4)[0, 0, 0] == expected


def test_downsample_full_grid_shapes() -> None:
    mapped = nyu36_to_11_table()[random_raw_labels(4)]
    t4, t16 = downsample_labels(mapped, 4), downsample_labels(mapped, 16)
    assert t4.shape == (60, 36, 60) and t4.dtype == np.uint8
    assert t16.shape == (15, 9, 15) and t16.dtype == np.uint8
    assert np.array_equal(t16, formats._downsample_labels_numpy(mapped, 16))


def test_downsample_rejects_bad_shape() -> None:
    with pytest.raises(ValueError):
        downsample_labels(np.zeros((5, 4, 4), np.uint8), 4)


# ------------------------------------------------------------------------------------------------- depth
def test_depth_rotation_known_values() -> None:
    # 1234 mm rotated left by 3 is 9872; 8192 mm (bit 13 set) wraps into bit 0
    assert encode_depth_png_values(np.array([1.234]))[0] == 9872
    assert encode_depth_png_values(np.array([8.192]))[0] == 1
    np.testing.assert_allclose(decode_depth_png_values(np.array([9872, 1, 0], np.uint16)), [1.234, 8.192, 0.0])


def test_depth_rotation_roundtrip_all_values() -> None:
    v = np.arange(65536, dtype=np.uint16)
    depth = decode_depth_png_values(v)
    assert depth.dtype == np.float32
    assert np.array_equal(encode_depth_png_values(depth), v)
