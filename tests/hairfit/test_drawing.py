"""Preview drawings: views are seen as a person standing there would see them, and nearer strands read on top."""

from __future__ import annotations

import numpy as np
import pytest

from hairfit.drawing import VIEWS, draw_views
from hairfit.errors import ParameterError
from hairfit.strands import StrandSet

RED = (0, 0, 255)  # BGR


def _line(a, b, n: int = 40) -> np.ndarray:
    return np.linspace(a, b, n, dtype=np.float32)


def _reddish(img: np.ndarray) -> np.ndarray:
    """Pixels whose red (BGR channel 2) stands out of green by more than 60."""
    return img[..., 2].astype(int) > img[..., 1].astype(int) + 60


def _panel(img: np.ndarray, k: int, size: int = 200) -> np.ndarray:
    return img[:, k * size : (k + 1) * size]


def test_view_triples_are_right_handed() -> None:
    for name, axes in VIEWS.items():
        r, u, b = (np.eye(3)[a] * s for a, s in axes)
        assert np.allclose(np.cross(r, u), b), name


def test_front_shows_the_subjects_left_on_the_right_and_back_mirrors_it() -> None:
    # a long strand at the subject's left (+x) and a short one (upper half only) at x = 0
    s = StrandSet.from_list([_line((80, 50, 0), (80, -50, 0)), _line((0, 50, 0), (0, 5, 0))])
    img = draw_views([(s, (0, 0, 0))], views=("front", "back"), size=200, depth_fade=0.0)
    for k, left_on_right in ((0, True), (1, False)):
        panel = _panel(img, k).min(axis=2)
        lower = np.argwhere(panel[110:170] < 128)[:, 1]  # only the +x strand reaches down there
        upper = np.argwhere(panel[40:90] < 128)[:, 1]  # both strands
        x_strand = float(np.median(lower))
        other = upper[np.abs(upper - x_strand) > 10]
        assert lower.size and other.size
        assert (x_strand > float(np.median(other))) == left_on_right, (k, x_strand, np.median(other))


def test_nearer_strand_is_drawn_over_the_farther_one() -> None:
    # a horizontal strand in front of the face plane (+z) crossing a vertical one behind it (-z)
    near = _line((-60, 0, 60), (60, 0, 60))
    far = _line((0, -60, -60), (0, 60, -60))
    for strands in ([near, far], [far, near]):  # the input order must not matter
        img = draw_views([(StrandSet.from_list(strands), (0, 0, 0))], views=("front", "back"), size=200, depth_fade=0.6)
        front, back = _panel(img, 0), _panel(img, 1)
        c = 100  # the crossing, at the centre of both panels
        # from the front the horizontal strand is near (dark) and the vertical one far (faded); from behind, the reverse
        assert front[c, 60:80].min() < 100 and back[c, 60:80].min() > 120
        assert back[60:80, c].min() < 100 and front[60:80, c].min() > 120
        assert abs(int(front[c - 1 : c + 2, c].min()) - int(front[c, 60:80].min())) < 30  # the near one wins at the crossing
        assert abs(int(back[c, c - 1 : c + 2].min()) - int(back[60:80, c].min())) < 30


def test_by_depth_lets_a_near_strand_of_an_early_layer_hide_a_far_one_of_a_later_layer() -> None:
    near = StrandSet.from_list([_line((-60, 0, 60), (60, 0, 60))])  # grey layer, in front (+z)
    far = StrandSet.from_list([_line((-60, 0, -60), (60, 0, -60))])  # red layer, behind, on the same image line
    layers = [(near, (128, 128, 128)), (far, RED)]
    c = 100
    stacked = _panel(draw_views(layers, views=("front",), size=200, depth_fade=0.0), 0)
    ordered = _panel(draw_views(layers, views=("front",), size=200, depth_fade=0.0, by_depth=True), 0)
    # layer order: the later (red) layer is on top wherever it is; by depth: the near grey strand hides it
    assert _reddish(stacked[c - 3 : c + 4]).sum() > 50
    assert _reddish(ordered[c - 3 : c + 4]).sum() == 0 and (ordered[c - 3 : c + 4].min(axis=2) < 200).sum() > 50


def test_flagged_picture_draws_a_strands_red_part_and_its_grey_rest_apart() -> None:
    from hairfit.drawing import FLAG_GREY, FLAG_RED, draw_flagged

    # one strand whose far half (z < 0) is flagged: seen from the side, both halves show, each in its colour
    # (were the grey drawn over the whole strand, its own grey could cover its red)
    pts = np.concatenate([_line((0, 0, 60), (0, 0, 1), 60), _line((0, 0, 0), (0, 0, -60), 61)])
    s = StrandSet.from_list([pts])
    flags = pts[:, 2] < 0
    side = draw_flagged(s, flags, views=("side",), size=200, depth_fade=0.0)
    grey = (np.abs(side.astype(int) - np.array(FLAG_GREY)).max(axis=2) < 40)
    assert _reddish(side).sum() > 20 and grey.sum() > 20
    assert FLAG_RED[2] > FLAG_RED[1] + 60  # what _reddish finds


def test_bad_options_are_one_line_errors() -> None:
    s = StrandSet.from_list([_line((0, 0, 0), (0, -50, 0))])
    with pytest.raises(ParameterError, match="unknown view"):
        draw_views([(s, RED)], views=("below",))
    with pytest.raises(ParameterError, match="depth_fade"):
        draw_views([(s, RED)], depth_fade=1.0)
