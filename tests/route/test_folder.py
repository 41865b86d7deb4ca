"""`route.folder`: a saved route loads back as it was, and every folder a follower could not follow is refused
with the reason; `select_nodes` and its one-frame-at-a-time `NodeSpacing` keep the same nodes."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from nwm_core.route.folder import NodeSpacing, Route, RouteCamera, RouteError, load_route, select_nodes

CAMERA = RouteCamera(32, 24, 90.0)


def make_route(nodes: int = 3, representation: str = "pixel", scans: bool = False) -> Route:
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (nodes, CAMERA.height, CAMERA.width, 3), dtype=np.uint8)
    poses = np.stack([np.arange(nodes, dtype=np.float64), np.zeros(nodes), np.linspace(0, 0.5, nodes)], axis=1)
    node_scans = [rng.normal(size=(10 + i, 2)).astype(np.float32) for i in range(nodes)] if scans else None
    return Route(frames, poses, np.arange(nodes, dtype=np.int64) * 1_000_000_000, CAMERA, representation,
                 scans=node_scans)


@pytest.fixture
def saved(tmp_path):
    return make_route().save(tmp_path / "route")


def edit_manifest(folder, edit) -> None:
    manifest = json.loads((folder / "manifest.json").read_text())
    edit(manifest)
    (folder / "manifest.json").write_text(json.dumps(manifest))


def test_a_saved_route_loads_back_exactly(saved):
    route = make_route()
    back = load_route(saved, representation="pixel", image_size=(32, 24))
    np.testing.assert_array_equal(back.frames, route.frames)  # PNG: lossless
    np.testing.assert_allclose(back.poses, route.poses)
    np.testing.assert_array_equal(back.stamps_ns, route.stamps_ns)
    assert (back.camera, back.representation, back.length_m) == (CAMERA, "pixel", pytest.approx(2.0))
    assert sorted(p.name for p in saved.iterdir()) == ["000.png", "001.png", "002.png", "manifest.json"]


def test_scans_travel_with_their_nodes_and_a_version_1_folder_still_loads(tmp_path):
    route = make_route(scans=True)
    folder = route.save(tmp_path / "route")
    back = load_route(folder)
    assert len(back.scans) == 3
    for loaded, taught in zip(back.scans, route.scans):
        np.testing.assert_array_equal(loaded, taught)
    make_route().save(folder)  # saved again without scans: the old scans go too
    assert not (folder / "scans.npz").exists() and load_route(folder).scans is None
    edit_manifest(folder, lambda m: (m.update(version=1), m.pop("scans")))  # as nwm wrote routes before scans
    assert load_route(folder).scans is None


@pytest.mark.parametrize("damage, reason", [
    (lambda f: np.savez(f / "scans.npz", **{"000": np.zeros((4, 2)), "001": np.zeros((4, 2))}), r"no scan for node"),
    (lambda f: np.savez(f / "scans.npz", **{k: np.full((4, 2), np.nan) for k in ("000", "001", "002")}),
     r"node 0's scan must be finite"),
    (lambda f: (f / "scans.npz").write_bytes(b"not a zip"), r"the scans do not load"),
    (lambda f: np.savez(f / "scans.npz", **{k: np.array([object()] * 4, dtype=object) for k in ("000", "001", "002")}),
     r"the scans do not load"),  # a pickle inside the archive is never unpickled
])
def test_damaged_scans_are_refused_with_the_reason(tmp_path, damage, reason):
    folder = make_route(scans=True).save(tmp_path / "route")
    damage(folder)
    with pytest.raises(RouteError, match=reason):
        load_route(folder)


def test_saving_again_replaces_the_old_route_whole(saved):
    make_route(nodes=2).save(saved)
    assert len(load_route(saved)) == 2 and not (saved / "002.png").exists()


@pytest.mark.parametrize("damage, reason", [
    (lambda f: (f / "001.png").unlink(), r"node frame 001.png is missing"),
    (lambda f: (f / "manifest.json").unlink(), r"no manifest.json \(an incomplete or unfinished route\)"),
    (lambda f: (f / "002.png").write_bytes(b"\x89PNG\r\n\x1a\n not really"), r"node frame 002.png does not decode"),
    (lambda f: (f / "manifest.json").write_text("{not json"), r"malformed manifest \(JSONDecodeError"),
    (lambda f: edit_manifest(f, lambda m: m["nodes"][0].pop("pose")), r"malformed manifest \(KeyError"),
    (lambda f: edit_manifest(f, lambda m: m.update(format="other")), r"not an nwm route \(format 'other'\)"),
    (lambda f: edit_manifest(f, lambda m: m.update(version=3)), r"route version 3, this nwm reads 1 and 2"),
    (lambda f: edit_manifest(f, lambda m: m.update(scans="scans.npz")), r"names scans.npz, which is missing"),
    (lambda f: edit_manifest(f, lambda m: m.update(scans="../elsewhere.npz")), r"scans must be 'scans.npz' or null"),
    (lambda f: edit_manifest(f, lambda m: m.update(nodes=[])), r"the route has no nodes"),
    (lambda f: edit_manifest(f, lambda m: m["nodes"][1].update(image="../001.png")),
     r"node frame ../001.png is missing"),
    (lambda f: edit_manifest(f, lambda m: m["nodes"][1].update(pose=[0.0, float("nan"), 0.0])), r"finite"),
    (lambda f: edit_manifest(f, lambda m: m["camera"].update(width=64)),
     r"000.png: a 32x24 frame in a route of 64x24 frames"),
])
def test_a_damaged_folder_is_refused_with_the_reason(saved, damage, reason):
    damage(saved)
    with pytest.raises(RouteError, match=reason):
        load_route(saved)


def test_a_route_of_another_model_or_camera_is_refused(saved, tmp_path):
    with pytest.raises(RouteError, match=r"taught with representation 'pixel', the model reads 'ae'"):
        load_route(saved, representation="ae")
    with pytest.raises(RouteError, match=r"taught with 32x24 frames, the camera now sends 64x48"):
        load_route(saved, image_size=(64, 48))
    with pytest.raises(RouteError, match="no such route folder"):
        load_route(tmp_path / "nowhere")


def test_a_route_needs_nodes_of_its_camera():
    with pytest.raises(RouteError, match="no nodes"):
        Route(np.zeros((0, 24, 32, 3), np.uint8), np.zeros((0, 3)), np.zeros(0, np.int64), CAMERA, "pixel")
    with pytest.raises(RouteError, match=r"frames must be uint8 \(24, 32, 3\)"):
        Route(np.zeros((1, 24, 30, 3), np.uint8), np.zeros((1, 3)), np.zeros(1, np.int64), CAMERA, "pixel")


def test_nodes_are_a_spacing_apart_or_a_turn_and_the_last_frame_is_the_goal():
    straight = np.stack([np.arange(0, 3.01, 0.25), np.zeros(13), np.zeros(13)], axis=1)  # 3 m in 25 cm steps
    np.testing.assert_array_equal(select_nodes(straight), [0, 4, 8, 12])
    np.testing.assert_array_equal(select_nodes(straight[:11]), [0, 4, 8, 10])  # 2.5 m: the last frame is the goal
    turn = np.stack([np.zeros(8), np.zeros(8), np.radians(np.arange(8) * 12.0)], axis=1)  # in place, 12 deg a frame
    np.testing.assert_array_equal(select_nodes(turn), [0, 3, 6, 7])
    spacing = NodeSpacing()
    assert [i for i, pose in enumerate(straight) if spacing.offer(pose)] == [0, 4, 8, 12]
    with pytest.raises(RouteError, match="spacing must be positive"):
        NodeSpacing(spacing_m=0.0)
    with pytest.raises(RouteError, match="spacing must be positive"):
        select_nodes(straight, spacing_deg=math.nan)
    with pytest.raises(RouteError, match="no frames were recorded"):
        select_nodes(np.zeros((0, 3)))
