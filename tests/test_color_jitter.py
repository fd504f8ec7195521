"""The paper presets' colour jitter = torchvision's ``ColorJitter(0.4, 0.4, 0.4)`` on a PIL image: against a
slow per-pixel reference written from Pillow's definitions, against PIL / torchvision themselves, and in the
dataset (random order per sample, raw image untouched, cpu presets unchanged)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from PIL import Image, ImageEnhance  # noqa: E402

from occbench_baselines.common.data import (  # noqa: E402
    DataConfig,
    SSCDataset,
    adjust_brightness_uint8,
    adjust_contrast_uint8,
    adjust_saturation_uint8,
    apply_color_jitter,
    color_jitter_uint8,
    hash_seed,
    jitter_params,
    pil_luma,
)

OURS = {"brightness": adjust_brightness_uint8, "contrast": adjust_contrast_uint8,
        "saturation": adjust_saturation_uint8}


def _slow_reference(image: np.ndarray, op: str, factor: float) -> np.ndarray:
    """Pixel by pixel from the definitions (Pillow Convert.c rgb2l, ImageStat mean, Blend.c; float32 maths)."""
    h, w, _ = image.shape

    def luma(px: np.ndarray) -> int:
        return (int(px[0]) * 19595 + int(px[1]) * 38470 + int(px[2]) * 7471 + 0x8000) >> 16

    alpha = np.float32(factor)
    if op == "contrast":
        total = sum(luma(image[y, x]) for y in range(h) for x in range(w))
        grey = int(total / (h * w) + 0.5)
    out = np.empty_like(image)
    for y in range(h):
        for x in range(w):
            for c in range(3):
                deg = {"brightness": 0, "contrast": grey if op == "contrast" else 0,
                       "saturation": luma(image[y, x])}[op]
                value = np.float32(deg) + alpha * np.float32(int(image[y, x, c]) - deg)
                out[y, x, c] = 0 if value <= 0 else 255 if value >= 255 else int(value)  # C's (UINT8) truncates
    return out


def test_ops_match_a_slow_reference_and_hand_cases():
    rng = np.random.default_rng(1)
    image = rng.integers(0, 256, (6, 7, 3), dtype=np.uint8)
    for factor in (0.6, 0.7312, 1.0, 1.25, 1.4, 0.0, 2.0):
        for op, fn in OURS.items():
            np.testing.assert_array_equal(fn(image, factor), _slow_reference(image, op, factor),
                                          err_msg=f"{op} {factor}")
    # by hand: brightness truncates (100 * 1.4 = 140, 101 * 0.6 = 60.6 -> 60), clips at 255
    px = np.array([[[100, 101, 200]]], dtype=np.uint8)
    assert adjust_brightness_uint8(px, 1.4).tolist() == [[[140, 141, 255]]]
    assert adjust_brightness_uint8(px, 0.6).tolist() == [[[60, 60, 120]]]
    # L of (100, 101, 200) = (1959500 + 3885470 + 1494200 + 32768) >> 16 = 112; saturation 0 -> grey
    assert pil_luma(px).tolist() == [[112]]
    assert adjust_saturation_uint8(px, 0.0).tolist() == [[[112, 112, 112]]]
    # contrast blends with the image's mean grey, rounded: two pixels L = 0 and 255 -> mean 127.5 -> 128
    two = np.array([[[0, 0, 0], [255, 255, 255]]], dtype=np.uint8)
    assert adjust_contrast_uint8(two, 0.5).tolist() == [[[64, 64, 64], [191, 191, 191]]]


def test_ops_equal_pil_image_enhance_bitwise():
    rng = np.random.default_rng(2)
    image = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    pil = Image.fromarray(image)
    enhancers = {"brightness": ImageEnhance.Brightness, "contrast": ImageEnhance.Contrast,
                 "saturation": ImageEnhance.Color}
    np.testing.assert_array_equal(pil_luma(image), np.asarray(pil.convert("L")))
    for factor in rng.uniform(0.6, 1.4, 40).astype(np.float32).tolist() + [0.6, 1.4, 1.0]:
        for op, fn in OURS.items():
            np.testing.assert_array_equal(fn(image, factor), np.asarray(enhancers[op](pil).enhance(factor)),
                                          err_msg=f"{op} {factor}")


def _torchvision():
    from occbench_baselines.common.unet2d import import_timm

    import_timm()  # declares the op schemas a CPU torchvision import needs (no compiled op is used)
    try:
        from torchvision import transforms
    except Exception as exc:  # noqa: BLE001
        pytest.skip(f"torchvision does not import here ({exc})")
    return transforms


def test_whole_jitter_equals_torchvision_color_jitter_on_pil():
    """Same order and factors (from torchvision's own get_params under one seed) -> the same bytes."""
    transforms = _torchvision()
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, (30, 40, 3), dtype=np.uint8)
    jitter = transforms.ColorJitter(brightness=0.4, contrast=0.4, saturation=0.4)
    orders = set()
    for seed in range(30):
        torch.manual_seed(seed)
        expected = np.asarray(jitter(Image.fromarray(image)))
        torch.manual_seed(seed)
        fn_idx, b, c, s, hue = transforms.ColorJitter.get_params(jitter.brightness, jitter.contrast,
                                                                 jitter.saturation, jitter.hue)
        assert hue is None
        order = [int(i) for i in fn_idx if int(i) != 3]
        orders.add(tuple(order))
        np.testing.assert_array_equal(apply_color_jitter(image, order, [b, c, s]), expected, err_msg=str(seed))
    assert len(orders) > 3  # the order really varies (30 draws of 6 orders)


def test_jitter_params_random_order_and_range():
    gen = torch.Generator().manual_seed(0)
    orders, factors = [], []
    for _ in range(600):
        order, fac = jitter_params(0.4, gen)
        orders.append(tuple(order))
        factors += fac
    assert sorted(set(orders)) == sorted({(0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)})
    assert min(orders.count(o) for o in set(orders)) > 60  # about 100 each
    assert 0.6 <= min(factors) < 0.62 and 1.38 < max(factors) <= 1.4
    # the order matters on 8-bit images (so a fixed order is not the same augmentation)
    image = np.random.default_rng(4).integers(0, 256, (20, 20, 3), dtype=np.uint8)
    assert not np.array_equal(apply_color_jitter(image, [0, 1, 2], [1.4, 0.6, 1.3]),
                              apply_color_jitter(image, [2, 1, 0], [1.4, 0.6, 1.3]))


def test_dataset_uses_it_in_training_only_and_keeps_raw_image():
    from room_fixture import FixtureReader

    from occbench.protocols import SplitSpec

    reader = FixtureReader(n_train=2, n_val=1)
    ids = reader.frame_ids(SplitSpec(name="train", frames={}, expected_frames=None))
    cfg = DataConfig(image_size=(64, 48), with_cp=False, with_raw_image=True, flip=False)
    assert cfg.color_jitter_mode == "torchvision"
    train = SSCDataset(reader, ids, cfg, train=True, seed=5)
    plain = SSCDataset(reader, ids, cfg, train=False, seed=5)
    item, ref = train[0], plain[0]
    assert torch.equal(item["raw_img"], ref["raw_img"])  # ISO's raw_img is the un-jittered image
    raw = item["raw_img"].numpy()
    gen = torch.Generator().manual_seed(hash_seed(5, 0, 0))  # the dataset's stream for (seed, epoch, index)
    expected = torch.from_numpy(color_jitter_uint8(raw, 0.4, gen)).permute(2, 0, 1).float() / 255.0
    mean, std = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1), torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)
    assert torch.equal(item["img"], (expected - mean) / std)  # jittered 8-bit image, then /255, then normalised
    assert not torch.equal(item["img"], ref["img"])
    # the cpu presets keep their jitter (fixed order on floats)
    from occbench_baselines import iso, monoscene

    assert monoscene.cpu_preset("synth-occscannet").data.color_jitter_mode == "float"
    assert iso.cpu_preset("synth-occscannet").data.color_jitter_mode == "float"
    assert monoscene.paper_preset("nyuv2").data.color_jitter_mode == "torchvision"
    assert iso.paper_preset("nyuv2").data.color_jitter_mode == "torchvision"
    from occbench.errors import UsageError

    with pytest.raises(UsageError, match="color_jitter_mode"):
        SSCDataset(reader, ids, DataConfig(color_jitter_mode="hsv"), train=True)
