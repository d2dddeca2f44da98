"""Stage 1: threshold methods, scopes, dtypes, despeckle, choice of the default."""

import numpy as np
import pytest

from airwayimg.errors import ParameterError
from airwayimg.reconstruct.threshold import (
    THRESHOLD_METHODS,
    ThresholdParams,
    despeckle,
    threshold_mask,
    threshold_value,
)

DTYPES = ["uint8", "uint16", "float32"]
FULL = {"uint8": 255, "uint16": 65535, "float32": 1.0}


def two_level_image(dtype, shape=(64, 64)):
    """Background 0.1, a bright square 0.8 (fractions of full scale) with mild noise."""
    rng = np.random.default_rng(1)
    img = np.full(shape, 0.1) + rng.normal(0, 0.02, shape)
    img[16:48, 16:48] = 0.8 + rng.normal(0, 0.02, (32, 32))
    img = np.clip(img, 0, 1) * FULL[dtype]
    return (np.rint(img) if dtype != "float32" else img).astype(dtype)


@pytest.fixture(scope="module")
def stacks(small_stacks):
    return small_stacks


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("method", ["otsu", "li", "mean", "isodata"])
def test_methods_find_the_square_every_dtype(dtype, method):
    img = two_level_image(dtype)
    mask = threshold_mask(img, method=method)
    truth = np.zeros(img.shape, bool)
    truth[16:48, 16:48] = True
    assert mask.dtype == bool and mask.shape == img.shape
    assert (mask == truth).mean() > 0.99
    v = threshold_value(img, method=method)
    assert 0.1 * FULL[dtype] < v < 0.8 * FULL[dtype]


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("method", ["triangle", "yen"])
def test_triangle_yen_values_in_range(dtype, method):
    """Triangle and Yen sit at the foot of a histogram peak on this clean two-level
    image (documented: they are not robust here); they still return a value in range."""
    img = two_level_image(dtype)
    v = threshold_value(img, method=method)
    assert float(img.min()) <= v <= float(img.max())


@pytest.mark.parametrize("dtype", DTYPES)
def test_dtypes_agree(dtype):
    ref = threshold_mask(two_level_image("float32"), method="otsu")
    got = threshold_mask(two_level_image(dtype), method="otsu")
    assert (ref == got).mean() > 0.999


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("method", list(THRESHOLD_METHODS) + [0.0, "5"])
def test_constant_image_gives_all_false(dtype, method):
    for shape in [(16, 16), (3, 16, 16)]:
        for value in (0, 7):
            img = np.full(shape, value, dtype=dtype)
            for scale in (1.0, 0.5):
                for scope in ("slice", "stack"):
                    mask = threshold_mask(img, method=method, scale=scale, scope=scope)
                    assert not mask.any()


def test_fixed_value_and_scale():
    img = np.arange(10, dtype=np.uint8).reshape(1, 10)
    np.testing.assert_array_equal(threshold_mask(img, method="4.5", despeckle_px=0)[0],
                                  np.arange(10) > 4.5)
    np.testing.assert_array_equal(threshold_mask(img, method=6, scale=0.5, despeckle_px=0)[0],
                                  np.arange(10) > 3)
    assert threshold_value(img, method="4.5") == 4.5
    np.testing.assert_array_equal(threshold_mask(img, value=7)[0], np.arange(10) > 7)


def test_scope_slice_vs_stack():
    a = two_level_image("float32")
    stack = np.stack([a, 0.5 * a])  # second slice dimmer: its square is at 0.4
    per_slice = threshold_mask(stack, method="otsu", scope="slice")
    once = threshold_mask(stack, method="otsu", scope="stack")
    assert per_slice[1, 16:48, 16:48].mean() > 0.99  # its own threshold finds it
    np.testing.assert_array_equal(per_slice[0], threshold_mask(a, method="otsu"))
    v_stack = threshold_value(stack, method="otsu")
    np.testing.assert_array_equal(once, despeckle(stack) > v_stack)


def test_despeckle_removes_single_pixels_only():
    img = np.zeros((40, 40), np.uint8)
    img[10:30, 10:30] = 200
    img[3, 3] = img[35, 20] = 250  # specks
    mask = threshold_mask(img, method="otsu")
    assert not mask[3, 3] and not mask[35, 20]
    # the 3x3 median only rounds the four corners of the square
    assert mask[11:29, 11:29].all() and mask.sum() == 400 - 4
    raw = threshold_mask(img, method="otsu", despeckle_px=0)
    assert raw[3, 3] and raw[35, 20]
    img2 = img.copy()
    despeckle(img2)
    np.testing.assert_array_equal(img, img2)  # input untouched


def test_nan_pixels_ignored_in_value():
    img = two_level_image("float32")
    img[0, 0] = np.nan
    v = threshold_value(img, method="otsu", despeckle_px=0)
    assert np.isfinite(v) and 0.1 < v < 0.8


def test_default_method_keeps_wall_without_background(stacks):
    """The default choice, measured on the synthetic truth (numbers in the module docstring).

    Default 'li' + 3x3 median: ~86 % of the wall kept (the dark cells, a few percent
    above the background, are lost here and bridged by the stick filter) and <= 2e-4
    of the exterior background let in. 'triangle' and 'yen' keep more wall (>= 90 %)
    but let in >= 10x more background, which the sticks turn into bridges.
    """
    p = ThresholdParams()
    assert p.method == "li" and p.despeckle_px == 3
    kept = {}
    for name, st in stacks.items():
        wall = st.wall_mask
        bg = ~(st.wall_mask | st.corner_mask | st.lumen_mask)
        for m in THRESHOLD_METHODS:
            t = threshold_mask(st.image, method=m)
            kept[name, m] = (t[wall].mean(), t[bg].mean())
        w, b = kept[name, "li"]
        assert w >= 0.85 and b <= 2e-4, (name, w, b)
        assert w >= kept[name, "otsu"][0]  # Li is the lower of the clean methods
        for loose in ("triangle", "yen"):
            wl, bl = kept[name, loose]
            assert wl >= 0.90 and bl >= 10 * b
        # without the median filter Li lets speckle through
        t0 = threshold_mask(st.image, method="li", despeckle_px=0)
        assert t0[bg].mean() > 5 * b


def test_params_and_bad_inputs():
    with pytest.raises(ParameterError, match="threshold_mask: method='otsuu' is not valid"):
        threshold_mask(np.zeros((4, 4)), method="otsuu")
    with pytest.raises(ParameterError, match="ThresholdParams: scope='volume'"):
        ThresholdParams(scope="volume")
    with pytest.raises(ParameterError, match="scale must be > 0"):
        ThresholdParams(scale=0)
    with pytest.raises(ParameterError, match="despeckle_px"):
        ThresholdParams(despeckle_px=2)
    with pytest.raises(ParameterError, match="threshold_value: image must be 2-D or 3-D"):
        threshold_value(np.zeros(5))
    with pytest.raises(ParameterError, match="threshold_mask: image is empty"):
        threshold_mask(np.zeros((0, 4)))
    with pytest.raises(ParameterError, match="image must be numeric"):
        threshold_mask(np.array([["a", "b"]]))
    with pytest.raises(ParameterError, match="not a finite intensity"):
        threshold_value(np.zeros((4, 4)), method="nan")
    with pytest.raises(ParameterError, match="value must be a number"):
        threshold_mask(np.zeros((4, 4)), value="x")
