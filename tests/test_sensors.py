"""Sensors on constructed scenes with hand-computed expectations (issue 3).

Scene: a straight two-way road along +x, the ego at the origin facing +x; camera at
(1.3, 0, 2.3), LiDAR at (1.3, 0, 2.5). Pinhole of the 256 px crop: f = 400 / (2 tan 50 deg)
= 167.82 px, principal point (128, 128).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from networks.geometry import Lane, MapGeometry, SignalLink
from sensors.bev import lidar_bev, lidar_bev_counts
from sensors.camera import render_camera
from sensors.config import BevConfig, CameraConfig, LidarConfig
from sensors.errors import NoEgoError
from sensors.lidar import LidarSweep, combine_sweeps, lidar_sweep
from sensors.synthetic import ego_state
from sumo_bridge.snapshot import ActorKind, Actors, LightState, Snapshot

F_PX = 400.0 / (2.0 * math.tan(math.radians(50.0)))
CAM_X, CAM_Z, LIDAR_Z = 1.3, 2.3, 2.5
NO_DROP = LidarConfig(dropoff_general=0.0, dropoff_zero_intensity=0.0)


def _road(signal_head: tuple[float, float, float] | None = None) -> MapGeometry:
    fwd = Lane("e_0", "e", 0, np.array([[-100.0, -1.75], [12.0, -1.75]]), 3.5, 13.9, 112.0, False)
    on = Lane("f_0", "f", 0, np.array([[18.0, -1.75], [200.0, -1.75]]), 3.5, 13.9, 182.0, False)
    back = Lane("b_0", "b", 0, np.array([[200.0, 1.75], [-100.0, 1.75]]), 3.5, 13.9, 300.0, False)
    links = ()
    if signal_head is not None:
        links = (SignalLink("t", 0, "e_0", ":j_0", "f_0", np.array([[12.0, 0.0], [12.0, -3.5]]),
                            np.array(signal_head)),)
    return MapGeometry(
        name="road", net_path="", bounds=np.array([-100.0, -20.0, 200.0, 20.0]),
        net_offset=np.zeros(2), lanes=(fwd, on, back), junctions=(), sidewalks=(),
        crossings=(), markings=(), buildings=(), props=(), signal_links=links, stop_zones=())


def _snapshot(boxes: list[tuple[float, float, float, float, float]],
              signal: list[LightState] | None = None) -> Snapshot:
    """Vehicles as (x, y, length, width, height) at yaw 0."""
    n = len(boxes)
    b = np.array(boxes, dtype=np.float64).reshape(n, 5)
    actors = Actors(ids=tuple(f"box{i}" for i in range(n)),
                    kind=np.full(n, ActorKind.VEHICLE, np.int64), position=b[:, :2],
                    yaw_rad=np.zeros(n), speed_mps=np.zeros(n), size=b[:, 2:],
                    lane_ids=("",) * n, signals=np.zeros(n, np.int64))
    return Snapshot(tick=0, time_s=0.0, ego=ego_state(np.zeros(2), 0.0), actors=actors,
                    signal_state=np.array(signal or [], dtype=np.int64))


def _changed(img: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return np.any(img != ref, axis=2)


def test_box_ahead_projects_where_the_pinhole_model_says() -> None:
    road, cfg = _road(), CameraConfig()
    empty = render_camera(_snapshot([]), road, cfg)
    img = render_camera(_snapshot([(10.0, 0.0, 4.0, 2.0, 1.5)]), road, cfg)
    rows, cols = np.nonzero(_changed(img, empty))
    depth = 10.0 - 2.0 - CAM_X  # front face 8 m ahead of the ego centre
    assert img.shape == (256, 256, 3) and img.dtype == np.uint8
    assert abs(rows.max() - (128.0 + F_PX * CAM_Z / depth)) <= 1.0  # bottom edge row 185.6
    half = F_PX * 1.0 / depth  # 25.05 px: half the 2 m width at 6.7 m
    assert abs(cols.min() - (128.0 - half)) <= 1.0
    assert abs(cols.max() - (128.0 + half)) <= 1.0
    assert abs((cols.min() + cols.max()) / 2.0 - 128.0) <= 0.5  # centred on the centre column


def test_smaller_output_scales_the_projection() -> None:
    road, cfg = _road(), CameraConfig(output_px=128)
    empty = render_camera(_snapshot([]), road, cfg)
    img = render_camera(_snapshot([(10.0, 0.0, 4.0, 2.0, 1.5)]), road, cfg)
    rows, cols = np.nonzero(_changed(img, empty))
    assert img.shape == (128, 128, 3)
    # crop pixel i -> (i + 0.5) / 2 - 0.5; bottom edge 185.6 -> 92.55, columns 103..153 -> 51..76
    assert abs(rows.max() - 92.55) <= 1.0
    assert abs(cols.min() - 51.2) <= 1.0 and abs(cols.max() - 76.3) <= 1.0


def test_lidar_returns_of_a_box_lie_on_its_front_face_and_roof() -> None:
    pts = np.concatenate([lidar_sweep(_snapshot([(10.0, 0.0, 4.0, 2.0, 1.5)]), _road(), NO_DROP,
                                      np.random.default_rng(0), phase=p) for p in (0, 1)])
    on_box = (np.abs(pts[:, 1]) < 1.0) & (pts[:, 0] > 7.0) & (pts[:, 0] < 12.5)
    face = on_box & (pts[:, 2] > 0.05) & (pts[:, 2] < 1.49)
    roof = on_box & (np.abs(pts[:, 2] - 1.5) < 1e-4)
    assert face.sum() > 20 and roof.sum() > 5
    np.testing.assert_allclose(pts[face, 0], 8.0, atol=1e-4)  # 10 m minus half of 4 m
    assert np.all((pts[roof, 0] >= 8.0 - 1e-4) & (pts[roof, 0] <= 12.0 + 1e-4))
    # Shadow: rays over the rear top edge (x = 12, z = 1.5) reach the ground at
    # x = 1.3 + 10.7 * 2.5 / 1.0 = 28.05; no ground returns behind the box before that.
    shadow = (np.abs(pts[:, 1]) < 0.9) & (pts[:, 0] > 12.5) & (pts[:, 0] < 27.5)
    assert shadow.sum() == 0
    assert np.any((np.abs(pts[:, 1]) < 0.9) & (pts[:, 0] > 28.1) & (pts[:, 0] < 32.0))


def test_box_hidden_behind_a_nearer_one_is_absent_from_camera_and_lidar() -> None:
    road, cfg = _road(), CameraConfig()
    near, far = (10.0, 0.0, 4.0, 2.4, 3.0), (25.0, 0.0, 4.0, 1.8, 1.5)  # near box > 2.5 m
    empty = render_camera(_snapshot([]), road, cfg)
    assert _changed(render_camera(_snapshot([far]), road, cfg), empty).sum() > 100
    only_near = render_camera(_snapshot([near]), road, cfg)
    np.testing.assert_array_equal(render_camera(_snapshot([near, far]), road, cfg), only_near)

    def sweep(boxes):
        return lidar_sweep(_snapshot(boxes), road, LidarConfig(), np.random.default_rng(3),
                           phase=0)

    assert np.any(np.abs(sweep([far])[:, 0] - 23.0) < 1e-4)  # visible alone: face at 23 m
    np.testing.assert_array_equal(sweep([near, far]), sweep([near]))


def test_bev_cells_follow_the_documented_convention() -> None:
    cfg = BevConfig()
    pts = np.array([[10.0, 3.0, 0.0], [10.0, 3.0, 1.0], [10.0, -15.9, 0.0],
                    [10.0, 20.0, 0.0], [0.5, 0.0, 0.0]] + [[20.0, -5.0, 0.2]] * 7)
    counts = lidar_bev_counts(pts, cfg)
    # row = floor((1.3 + 32 - x) * 8), column = floor((16 - y) * 8)
    assert counts[0, 186, 104] == 1 and counts[1, 186, 104] == 1
    assert counts[0, 186, 255] == 1  # 15.9 m right is the last column
    assert counts[0, 106, 168] == 5  # seven points clipped at 5
    assert counts.sum() == 8  # y = 20 m (inside the cvpr2021 bug's range) and x < 1.3 dropped
    bev = lidar_bev(pts, cfg)
    assert bev.dtype == np.float32 and bev[0, 106, 168] == 1.0 and bev[0, 186, 104] == 0.2


def test_empty_flat_road_gives_returns_only_in_channel_0() -> None:
    rng = np.random.default_rng(0)
    pts = np.concatenate([lidar_sweep(_snapshot([]), _road(), LidarConfig(), rng, phase=p)
                          for p in (0, 1)])
    counts = lidar_bev_counts(pts, BevConfig())
    assert counts[0].sum() > 1000 and counts[1].sum() == 0
    np.testing.assert_allclose(pts[:, 2], 0.0, atol=1e-4)
    assert np.all(np.hypot(pts[:, 0] - 1.3, pts[:, 1]) <= 85.0)


def test_dropout_and_noise_are_seeded() -> None:
    cfg = LidarConfig(noise_std_m=0.05)
    snap, road = _snapshot([(10.0, 0.0, 4.0, 2.0, 1.5)]), _road()
    a = lidar_sweep(snap, road, cfg, np.random.default_rng(7), phase=0)
    b = lidar_sweep(snap, road, cfg, np.random.default_rng(7), phase=0)
    c = lidar_sweep(snap, road, cfg, np.random.default_rng(8), phase=0)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)
    full = lidar_sweep(snap, road, NO_DROP, np.random.default_rng(7), phase=0)
    assert 0.45 < len(a) / len(full) < 0.6  # CARLA's 45 % general drop-off, plus intensity


def test_halves_cover_front_and_back_and_combine_in_the_latest_frame() -> None:
    snap, road = _snapshot([]), _road()
    first = lidar_sweep(snap, road, NO_DROP, np.random.default_rng(0), phase=0)
    second = lidar_sweep(snap, road, NO_DROP, np.random.default_rng(0), phase=1)
    az0 = np.arctan2(first[:, 1], first[:, 0] - 1.3)
    az1 = np.arctan2(second[:, 1], second[:, 0] - 1.3)
    step = 2.0 * math.pi / NO_DROP.columns_per_revolution  # 937 columns: 468 then 469
    assert np.all(az0 >= -1e-6) and np.all(az0 < math.pi - step / 2)  # left half first
    assert np.all((az1 <= 1e-6) | (az1 >= math.pi - 1.5 * step))  # then the right half
    prev = LidarSweep(first, np.array([0.0, 0.0]), 0.0, 0)
    cur = LidarSweep(second, np.array([1.0, 0.0]), 0.0, 1)
    combined = combine_sweeps([prev, cur])
    np.testing.assert_allclose(combined[: len(first), 0], first[:, 0] - 1.0, atol=1e-5)
    np.testing.assert_array_equal(combined[len(first):], second)
    # The histogram of the revolution without the combined cloud is the same to the bit,
    # also when the ego turned between the halves.
    from sensors.lidar import sweeps_bev_counts

    turned = LidarSweep(second, np.array([1.2, 0.3]), 0.35, 1)
    counts = sweeps_bev_counts([prev, turned], BevConfig())
    assert counts.sum() > 1000
    np.testing.assert_array_equal(counts,
                                  lidar_bev_counts(combine_sweeps([prev, turned]), BevConfig()))
    assert not np.array_equal(counts, sweeps_bev_counts([prev, cur], BevConfig()))


def test_traffic_light_head_shows_the_signal_colour() -> None:
    head = (15.0, -3.0, 5.0)
    road, cfg = _road(signal_head=head), CameraConfig()
    depth = 15.0 - 0.175 - 0.01 - CAM_X  # lamps on the head's front face
    col = round(128.0 + F_PX * 3.0 / depth)
    red_row = round(128.0 - F_PX * (5.0 + 0.32 - CAM_Z) / depth)
    green_row = round(128.0 - F_PX * (5.0 - 0.32 - CAM_Z) / depth)
    red = render_camera(_snapshot([], [LightState.RED]), road, cfg).astype(int)
    green = render_camera(_snapshot([], [LightState.GREEN]), road, cfg).astype(int)
    r_px, g_px = red[red_row, col], green[green_row, col]
    assert r_px[0] > 200 and r_px[1] < 80  # red lamp lit
    assert g_px[1] > 200 and g_px[0] < 80  # green lamp lit
    assert green[red_row, col].max() < 80 and red[green_row, col].max() < 80  # others dark


def test_a_distant_signal_stays_readable_at_the_small_resolution() -> None:
    # 30 m ahead at 128 px a 0.24 m lamp would be 0.7 px; lit, it glows >= 3 px across.
    road, cfg = _road(signal_head=(31.3, -3.0, 5.0)), CameraConfig(output_px=128)

    def lit(state: LightState, channel: int) -> int:
        img = render_camera(_snapshot([], [state]), road, cfg).astype(int)
        others = np.delete(img, channel, axis=2).max(axis=2)
        return int(((img[..., channel] > 200) & (others < 120)).sum())

    assert lit(LightState.GREEN, 1) >= 6 and lit(LightState.GREEN, 0) == 0
    assert lit(LightState.RED, 0) >= 6 and lit(LightState.RED, 1) == 0


def test_no_ego_is_a_specific_error() -> None:
    snap = Snapshot(tick=0, time_s=0.0, ego=None, actors=Actors.empty(),
                    signal_state=np.zeros(0, np.int64))
    with pytest.raises(NoEgoError):
        render_camera(snap, _road(), CameraConfig())
    with pytest.raises(NoEgoError):
        lidar_sweep(snap, _road(), LidarConfig(), np.random.default_rng(0), phase=0)


def test_configs_reject_nonsense() -> None:
    with pytest.raises(ValueError):
        CameraConfig(hfov_deg=190.0)
    with pytest.raises(ValueError):
        CameraConfig(crop_top_px=100)
    with pytest.raises(ValueError):
        LidarConfig(dropoff_general=1.0)
    with pytest.raises(ValueError):
        BevConfig(clip_count=300)


def test_raised_sidewalk_returns_at_kerb_height() -> None:
    base = _road()
    walk = np.array([[-100.0, -3.5], [200.0, -3.5], [200.0, -6.5], [-100.0, -6.5]])
    road = MapGeometry(**{**{f: getattr(base, f) for f in MapGeometry.__slots__},
                          "name": "road+walk", "sidewalks": (walk,)})
    pts = np.concatenate([lidar_sweep(_snapshot([]), road, NO_DROP, np.random.default_rng(0),
                                      phase=p) for p in (0, 1)])
    on_walk = (pts[:, 1] < -4.0) & (pts[:, 1] > -6.0) & (np.abs(pts[:, 0]) < 30.0)
    on_road = (np.abs(pts[:, 1]) < 3.0) & (np.abs(pts[:, 0]) < 30.0)
    assert on_walk.sum() > 50
    np.testing.assert_allclose(pts[on_walk, 2], 0.15, atol=1e-4)  # KERB_HEIGHT_M
    np.testing.assert_allclose(pts[on_road, 2], 0.0, atol=1e-4)


def test_camera_output_does_not_depend_on_the_tile_cache() -> None:
    from sensors.scene import static_scene

    road, cfg = _road(), CameraConfig()
    snap = _snapshot([(10.0, 0.0, 4.0, 2.0, 1.5)])
    first = render_camera(snap, road, cfg)
    far = Snapshot(tick=0, time_s=0.0, ego=ego_state(np.array([150.0, 0.0]), 0.0),
                   actors=Actors.empty(), signal_state=np.zeros(0, np.int64))
    render_camera(far, road, cfg)  # loads other tiles
    static_scene(road).tiles.clear()
    np.testing.assert_array_equal(render_camera(snap, road, cfg), first)


def test_braking_vehicle_shows_lit_rear_lamps() -> None:
    def snap(signals: int) -> Snapshot:
        actors = Actors(ids=("lead",), kind=np.array([ActorKind.VEHICLE]),
                        position=np.array([[10.0, 0.0]]), yaw_rad=np.zeros(1),
                        speed_mps=np.zeros(1), size=np.array([[4.0, 2.0, 1.5]]),
                        lane_ids=("",), signals=np.array([signals]))
        return Snapshot(0, 0.0, ego_state(np.zeros(2), 0.0), actors, np.zeros(0, np.int64))

    road, cfg = _road(), CameraConfig()
    braking, rolling = render_camera(snap(8), road, cfg), render_camera(snap(0), road, cfg)
    # Lamps 0.75 m either side at 0.58 m height on the rear face 6.68 m from the camera.
    depth = 10.0 - 2.0 - 0.02 - CAM_X
    row = round(128.0 + F_PX * (CAM_Z - 0.55 * 1.5 * 0.7) / depth)
    for y in (0.75, -0.75):
        col = round(128.0 - F_PX * y / depth)
        assert tuple(braking[row, col]) == (255, 35, 30)
        assert tuple(rolling[row, col]) != (255, 35, 30)


def test_signal_head_also_hangs_across_the_junction() -> None:
    base = _road(signal_head=(15.0, -3.0, 5.0))
    via = Lane(":j_0", ":j", 0, np.array([[12.0, -1.75], [18.0, -1.75]]), 3.5, 13.9, 6.0, True)
    road = MapGeometry(**{**{f: getattr(base, f) for f in MapGeometry.__slots__},
                          "lanes": base.lanes + (via,)})
    img = render_camera(_snapshot([], [LightState.GREEN]), road, CameraConfig()).astype(int)
    # Copy at 15 + 6 m junction depth + 2 m = 23 m; its green lamp 0.32 m below 5 m.
    depth = 23.0 - 0.175 - 0.01 - CAM_X
    px = img[round(128.0 - F_PX * (5.0 - 0.32 - CAM_Z) / depth), round(128.0 + F_PX * 3.0 / depth)]
    assert px[1] > 200 and px[0] < 80


def test_ground_texture_is_fixed_to_the_world_so_tiles_meet_without_seams() -> None:
    # Two windows of one class raster, the second starting 37 px right and 70 px down:
    # where they overlap their colours agree; each colour lies within the grain amplitude
    # of its class colour (saturated at 0 and 255), and the grain is not flat.
    from sensors.raster import GROUND_RGB, TEXTURE_AMPLITUDE, textured

    ppm = 10.0
    classes = np.random.default_rng(0).integers(0, len(GROUND_RGB), (300, 400)).astype(np.uint8)
    whole = textured(classes, (-12.3, 45.6), ppm)
    part = textured(classes[70:, 37:], (-12.3 + 3.7, 45.6 - 7.0), ppm)
    np.testing.assert_array_equal(part, whole[70:, 37:])
    base = GROUND_RGB[classes].astype(np.int16)
    low, high = np.clip(base - TEXTURE_AMPLITUDE, 0, 255), np.clip(base + TEXTURE_AMPLITUDE, 0, 255)
    assert ((whole >= low) & (whole <= high)).all()
    road = classes == 1
    assert whole[road].std() > 2.0


def _boxes_all_around(ego_xy: np.ndarray) -> list[tuple[float, float, float, float, float]]:
    """Vehicles every 30 deg at 6-20 m around a point, some right by the +-90 deg line."""
    out = []
    for k, az in enumerate(np.radians(np.arange(0.0, 360.0, 30.0) + 1.0)):
        r = 6.0 + (k % 4) * 4.5
        out.append((ego_xy[0] + r * math.cos(az), ego_xy[1] + r * math.sin(az), 4.0, 2.0, 1.5))
    return out


def _turning_snapshot(tick: int, xy: tuple[float, float], yaw: float) -> Snapshot:
    snap = _snapshot(_boxes_all_around(np.array([3.0, 0.0])))
    return Snapshot(tick=tick, time_s=0.05 * tick, ego=ego_state(np.array(xy), yaw),
                    actors=snap.actors, signal_state=snap.signal_state)


@pytest.mark.parametrize("phase", [0, 1])
def test_a_window_casts_the_points_of_the_whole_phase_there_and_draws_the_same_numbers(
        phase) -> None:
    snap, road, cfg = _turning_snapshot(phase, (3.0, 0.0), 0.4), _road(), LidarConfig()
    rng_full, rng_win = np.random.default_rng(5), np.random.default_rng(5)
    full = lidar_sweep(snap, road, cfg, rng_full, phase=phase)
    window = math.radians(100.0)
    part = lidar_sweep(snap, road, cfg, rng_win, phase=phase, window_rad=window)
    az = np.arctan2(full[:, 1], full[:, 0] - cfg.mount_m[0])
    inside = np.abs(az) <= window + 1e-5
    assert 0 < len(part) < len(full)
    np.testing.assert_array_equal(part, full[inside])
    assert rng_full.random() == rng_win.random()  # later sweeps are unchanged


@pytest.mark.parametrize("turn_deg", [25.0, -25.0])
def test_the_bev_window_loses_no_point_while_the_ego_turns_hard(turn_deg) -> None:
    # One tick apart the ego moved 1.5 m and turned 25 deg: the BEV of the windowed
    # revolution (previous half moved into this tick's frame) equals the whole one's.
    # Turning left, the previous (left) half feeds the BEV from up to 115 deg.
    from sensors.rig import SensorRig

    rig, road = SensorRig(), _road()
    assert rig.bev_window_rad is not None
    first = 2 if turn_deg > 0 else 1  # phase 0 (left half) before a left turn
    previous = _turning_snapshot(first, (3.0, 0.0), 0.2)
    current = _turning_snapshot(first + 1, (4.45, 0.4), 0.2 + math.radians(turn_deg))
    windowed = rig.lidar_counts(previous, current, road, np.random.default_rng(1))
    whole = lidar_bev_counts(rig.lidar_points(previous, current, road, np.random.default_rng(1)),
                             rig.bev_config)
    assert whole.sum() > 1000
    np.testing.assert_array_equal(windowed, whole)


def test_revolution_windows_widen_with_the_turn_and_open_fully_when_the_sensor_went_back(
        ) -> None:
    from sensors.bev import WINDOW_SLACK_RAD, revolution_casts
    from sensors.rig import SensorRig

    bev, lidar = BevConfig(), LidarConfig()
    here = math.pi / 2 + WINDOW_SLACK_RAD
    still = ego_state(np.zeros(2), 0.3)
    assert revolution_casts(bev, lidar, still, still)[0] == (here, here)
    turned = ego_state(np.array([-0.5, -0.2]), 0.3 - math.radians(10.0))  # 0.5 m back
    before, now = revolution_casts(bev, lidar, turned, still)[0]
    assert now == here and before == pytest.approx(here + math.radians(10.0))
    ahead = ego_state(np.array([math.cos(0.3), math.sin(0.3)]), 0.3)  # 1 m ahead of now
    assert revolution_casts(bev, lidar, ahead, still)[0] == (None, here)
    # The rig's BEV of such a pair is still the whole revolution's.
    rig, road = SensorRig(), _road()
    previous = _turning_snapshot(2, (4.0, 0.0), 0.0)
    current = _turning_snapshot(3, (3.0, 0.0), 0.0)
    whole = rig.lidar_points(previous, current, road, np.random.default_rng(4))
    np.testing.assert_array_equal(rig.lidar_counts(previous, current, road,
                                                   np.random.default_rng(4)),
                                  lidar_bev_counts(whole, rig.bev_config))


def test_nearby_walls_and_props_match_a_fresh_selection_wherever_asked() -> None:
    # The scene keeps its last few selections per cell range; asked at many places, each
    # at both radii, in an order that revisits ranges, it must answer as a fresh selection
    # does and hold every piece and prop within the radius (what the sensors rely on).
    from sensors.scene import PROP_REACH_M, WALL_PIECE_M, build_static_scene
    from sensors.synthetic import grid_town

    scene = build_static_scene(grid_town(blocks=4))
    rng = np.random.default_rng(0)
    places = rng.uniform(-50.0, 250.0, (30, 2))
    for xy, radius in [(places[i % 12], (40.0, 85.0)[(i // 12) % 2]) for i in range(60)]:
        walls = scene.walls_near(xy, radius)
        within = np.hypot(*(scene.walls.mid - xy).T) <= radius
        assert {tuple(p) for p in scene.walls.p0[within]} <= {tuple(p) for p in walls.p0}
        props_within = np.hypot(*(scene.props.centre - xy).T) <= radius
        assert {tuple(c) for c in scene.props.centre[props_within]} <= \
            {tuple(c) for c in scene.props_near(xy, radius).centre}
        fresh = scene.walls.take(scene.wall_index.near(xy, radius + WALL_PIECE_M / 2.0))
        np.testing.assert_array_equal(walls.p0, fresh.p0)
        np.testing.assert_array_equal(walls.height, fresh.height)
        props = scene.props_near(xy, radius)
        fresh_props = scene.props.take(scene.prop_index.near(xy, radius + PROP_REACH_M))
        np.testing.assert_array_equal(props.centre, fresh_props.centre)
    assert len(scene.walls_cache) <= 4 and len(scene.props_cache) <= 4


def test_lidar_draws_skip_exactly_what_a_full_draw_would_make() -> None:
    from sensors.lidar import _draws

    for total, lo, hi in [(100, 0, 100), (100, 10, 60), (1000, 999, 1000), (50, 20, 20)]:
        skipping, drawing = np.random.default_rng(7), np.random.default_rng(7)
        skipping.random(3), drawing.random(3)
        np.testing.assert_array_equal(_draws(skipping, total, slice(lo, hi)),
                                      drawing.random(total)[lo:hi])
        assert skipping.bit_generator.state == drawing.bit_generator.state
    other = np.random.Generator(np.random.MT19937(7))  # no advance(): drawn in full
    np.testing.assert_array_equal(_draws(other, 10, slice(2, 5)),
                                  np.random.Generator(np.random.MT19937(7)).random(10)[2:5])


def test_camera_region_holds_every_actor_the_camera_draws() -> None:
    """A braking car whose centre lies just past the draw distance still shows its brake
    lamps: the rig's camera region keeps it, so a snapshot read for it draws the same."""
    import dataclasses

    from sensors.rig import SensorRig

    rig = SensorRig()
    rig.camera_config = dataclasses.replace(rig.camera_config, draw_distance_m=20.0)
    road = _road()
    snap = _snapshot([(CAM_X + 21.5, -1.75, 4.0, 1.8, 1.5)])
    braking = dataclasses.replace(snap, actors=dataclasses.replace(
        snap.actors, signals=np.array([8], np.int64)))
    assert braking.ego is not None
    lit = render_camera(braking, road, rig.camera_config)
    assert _changed(lit, render_camera(snap, road, rig.camera_config)).any()  # lamps drawn
    region = rig.camera_region(braking.ego)
    assert region.contains(braking.actors.position).all()


def _busy_town_snapshot(seed: int, tick: int, forward_m: float = 0.0, turn_rad: float = 0.0
                        ) -> tuple[Snapshot, MapGeometry]:
    """A grid town with buildings, props and 300 cars, some straddling any reach; the ego
    moved ``forward_m`` along its heading and turned ``turn_rad``."""
    import dataclasses

    from sensors.synthetic import busy_snapshot, grid_town

    town = grid_town(blocks=4)
    snap = busy_snapshot(town, seed=seed, vehicles=300, ego_lane=5 + seed)
    assert snap.ego is not None
    yaw = snap.ego.yaw_rad
    xy = snap.ego.position + forward_m * np.array([math.cos(yaw), math.sin(yaw)])
    return dataclasses.replace(snap, tick=tick, ego=ego_state(xy, yaw + turn_rad)), town


def _rows_kept(full: np.ndarray, part: np.ndarray) -> np.ndarray:
    """Which rows of ``full`` are in ``part`` (one point per ray: rows do not repeat)."""
    rows = {row.tobytes() for row in part}
    return np.array([row.tobytes() in rows for row in full], dtype=bool)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_reach_keeps_exactly_the_whole_sweeps_points_within_it(seed) -> None:
    # Objects wholly beyond the reach are not tested: the rays that end within it must
    # still end where the whole sweep ends them, and nothing beyond it comes back.
    snap, town = _busy_town_snapshot(seed, tick=seed)
    cfg, reach = LidarConfig(), 25.0
    rng_full, rng_part = np.random.default_rng(seed), np.random.default_rng(seed)
    full = lidar_sweep(snap, town, cfg, rng_full, phase=seed)
    part = lidar_sweep(snap, town, cfg, rng_part, phase=seed, reach_m=reach)
    d = np.hypot(full[:, 0] - cfg.mount_m[0], full[:, 1] - cfg.mount_m[1])
    near, far = d < reach - 1e-3, d > reach + 1e-3
    assert near.sum() > 1000 and far.sum() > 200
    kept = _rows_kept(full, part)
    np.testing.assert_array_equal(full[kept], part)
    assert kept[near].all() and not kept[far].any()
    high = full[:, 2] > 0.5  # boxes and walls, not only the ground, end within the reach
    assert (near & high).sum() > 100
    assert rng_full.random() == rng_part.random()


@pytest.mark.parametrize("noise_m", [0.0, 0.05])
def test_a_sweep_keeps_carlas_dropout_of_every_rays_nearest_hit(noise_m) -> None:
    # The sweep casts no ground ray that its dropout number drops and selects its points
    # in one compiled pass: they must be CARLA's selection from the range image of every
    # ray, point for point, with the intensity-based dropout and the noise along the ray.
    from sensors.lidar import _fan, range_image

    snap, town = _busy_town_snapshot(1, tick=1)
    cfg = LidarConfig(noise_std_m=noise_m)
    points = lidar_sweep(snap, town, cfg, np.random.default_rng(4), phase=1)
    rng = np.random.default_rng(4)
    total = len(_fan(cfg, 1).directions[0])
    general, keep_draw = rng.random(total), rng.random(total)
    noise = rng.normal(0.0, noise_m, total) if noise_m else np.zeros(total)
    t = range_image(snap, town, cfg, 1).reshape(-1)
    intensity = np.exp(-cfg.atmosphere_attenuation * t)
    p_drop = np.maximum(cfg.dropoff_zero_intensity
                        * (1.0 - intensity / cfg.dropoff_intensity_limit), 0.0)
    kept = (general >= cfg.dropoff_general) & (t <= cfg.range_m) & (keep_draw >= p_drop)
    assert 0.3 < kept.mean() < 0.6  # about CARLA's 45 % general dropout, and no sky
    ranges = (t + noise)[kept].astype(np.float32)
    expected = np.stack([d[kept] * ranges + np.float32(m) for d, m in
                         zip(_fan(cfg, 1).directions, cfg.mount_m, strict=True)]
                        + [intensity[kept].astype(np.float32)], axis=1)
    np.testing.assert_array_equal(points, expected)


def test_the_rigs_reaches_give_the_whole_revolutions_bev_in_a_busy_town() -> None:
    # The collector's pair of half sweeps: the ego moved 4 m and turned 20 deg between
    # them, so the previous half is seen from a sensor 4 m behind.
    from sensors.rig import SensorRig

    rig = SensorRig()
    previous, town = _busy_town_snapshot(2, tick=5)
    current, _ = _busy_town_snapshot(2, tick=6, forward_m=4.0, turn_rad=math.radians(20.0))
    fast = rig.lidar_counts(previous, current, town, np.random.default_rng(7))
    whole = lidar_bev_counts(rig.lidar_points(previous, current, town,
                                              np.random.default_rng(7)), rig.bev_config)
    assert whole.sum() > 5000 and whole[1].sum() > 500
    np.testing.assert_array_equal(fast, whole)


def test_the_evaluations_lidar_gives_the_whole_revolutions_bev_tick_after_tick() -> None:
    # The sensor source sweeps before it knows the next pose: its reach must hold for any
    # next pose within a tick's motion, here 4.9 m ahead with turns either way.
    from sensors.lidar import Lidar
    from sensors.rig import SensorRig

    rig = SensorRig()
    fast = Lidar(rig.lidar_config, np.random.default_rng(3), rig.bev_window_rad,
                 rig.bev_reach_m)
    whole = Lidar(rig.lidar_config, np.random.default_rng(3))
    for tick, (ahead, turn) in enumerate([(0.0, 0.0), (4.9, 0.3), (9.8, -0.2), (14.0, 0.1)]):
        snap, town = _busy_town_snapshot(4, tick=tick, forward_m=ahead, turn_rad=turn)
        fast.step(snap, town)
        whole.step(snap, town)
        bev = lidar_bev_counts(whole.points(), rig.bev_config)
        assert bev.sum() > 3000
        np.testing.assert_array_equal(lidar_bev_counts(fast.points(), rig.bev_config), bev)


def _brute_solid_ranges(origin: np.ndarray, az: np.ndarray, elev: np.ndarray, walls,
                        boxes) -> np.ndarray:
    """Nearest hit (R,) [m] of rays (world azimuth, elevation) on every wall piece and
    every box, no culling: each ray against each object."""
    ca, sa, ce, se = np.cos(az), np.sin(az), np.cos(elev), np.sin(elev)
    d = np.stack([ca * ce, sa * ce, se], 1)  # (R, 3)
    best = np.full(len(az), np.inf)
    # walls: the ray's horizontal line against the segment, then the hit's height
    w0, e = walls.p0 - origin[:2], walls.p1 - walls.p0
    denom = ca[:, None] * e[None, :, 1] - sa[:, None] * e[None, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        r = (w0[None, :, 0] * e[None, :, 1] - w0[None, :, 1] * e[None, :, 0]) / denom
        u = (w0[None, :, 0] * sa[:, None] - w0[None, :, 1] * ca[:, None]) / denom
    z = origin[2] + r * np.tan(elev)[:, None]
    ok = (r > 0.05) & (u >= 0.0) & (u <= 1.0) & (z >= 0.0) & (z <= walls.height[None, :])
    best = np.minimum(best, np.where(ok, r / ce[:, None], np.inf).min(axis=1, initial=np.inf))
    # boxes: slab test in each box's frame
    c, s = np.cos(boxes.yaw), np.sin(boxes.yaw)
    p = origin[:2] - boxes.centre
    o = np.stack([c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1],
                  origin[2] - boxes.z0], 1)  # (B, 3)
    dl = np.stack([c[None] * d[:, :1] + s[None] * d[:, 1:2],
                   -s[None] * d[:, :1] + c[None] * d[:, 1:2],
                   np.broadcast_to(d[:, 2:], (len(d), len(c)))], 2)  # (R, B, 3)
    lo = np.stack([-boxes.size[:, 0] / 2, -boxes.size[:, 1] / 2, np.zeros(len(c))], 1)
    hi = np.stack([boxes.size[:, 0] / 2, boxes.size[:, 1] / 2, boxes.size[:, 2]], 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo[None] - o[None]) / dl, (hi[None] - o[None]) / dl
    t_in = np.nanmax(np.minimum(t1, t2), axis=2)
    t_out = np.nanmin(np.maximum(t1, t2), axis=2)
    hit = (t_out >= t_in) & (t_in > 0.0)
    return np.minimum(best, np.where(hit, t_in, np.inf).min(axis=1, initial=np.inf))


def _low_wall_scene() -> tuple[Snapshot, MapGeometry]:
    """The road with a 3 m building 12 m ahead (its top below the upper beams) and, behind
    it, a 6 m tall box and a taller building: they show above the low one."""
    import dataclasses

    from networks.geometry import Building

    def rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])

    town = dataclasses.replace(_road(), buildings=(
        Building(rect(12.0, -6.0, 16.0, 6.0), 3.0), Building(rect(40.0, -30.0, 50.0, 30.0), 20.0)))
    return _snapshot([(25.0, 2.0, 4.0, 2.0, 6.0), (8.0, -4.0, 4.0, 2.0, 1.5)]), town


@pytest.mark.parametrize("scene", ["busy 0", "busy 3", "low wall"])
def test_lidar_ranges_equal_every_ray_against_every_object(scene) -> None:
    # The sweep tests a ray only against the objects whose azimuth and elevation bands
    # hold it, and not against those behind a blocking wall: that culling must lose no
    # hit. Reference: each of a window's rays against every wall and box of the scene.
    from sensors.lidar import _ground, _range_image, _rays
    from sensors.scene import Boxes, actor_boxes, head_boxes, static_scene

    seed = 0 if scene == "low wall" else int(scene.split()[1])
    snap, town = _low_wall_scene() if scene == "low wall" else _busy_town_snapshot(seed, seed)
    cfg = LidarConfig()
    rays = _rays(snap, cfg, seed % cfg.ticks_per_revolution, window_rad=0.5)
    image = _range_image(rays, snap, town)
    scene = static_scene(town)
    boxes = Boxes.concat([actor_boxes(snap.actors, False), scene.props,
                          head_boxes(scene.heads)])
    near = np.hypot(*(boxes.centre - rays.origin[:2]).T) < cfg.range_m + 10.0
    walls_near = np.hypot(*(scene.walls.mid - rays.origin[:2]).T) < cfg.range_m + 10.0
    az = np.repeat(rays.az_world, len(rays.channels.elev))
    elev = np.tile(rays.channels.elev, len(rays.az_world))
    solid = np.concatenate([
        _brute_solid_ranges(rays.origin, az[k:k + 512], elev[k:k + 512],
                            scene.walls.take(walls_near), boxes.take(near))
        for k in range(0, len(az), 512)])
    expected = np.minimum(_ground(rays, town).reshape(-1), solid)
    expected[expected > cfg.range_m] = np.inf  # beyond the range nothing is kept
    got = image.reshape(-1)
    got = np.where(got > cfg.range_m, np.inf, got)
    assert (solid <= expected).sum() > 500  # walls and cars are hit, not only the ground
    # float32 ray directions in the slab test: ranges agree to ~1e-7, a lost hit by metres
    np.testing.assert_allclose(got, expected, rtol=1e-6)
