"""The segmentation sensor: occlusion by bushes and crests, the error model against its configuration,
spatially and temporally correlated errors, calibrated and over-confident probabilities, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.config import SegmentationConfig, load_world_config
from sim.segmentation import CorrelatedErrorField, ErrorModel, normal_cdf
from sim.simulator import Simulator
from stack.config import ConfigError
from stack.experiments.bench_perception import measure_perception


def _quaternion(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def _inside_a_bush(world, pts: np.ndarray) -> np.ndarray:
    b = world.bushes
    d = np.hypot(pts[:, None, 0] - b.position[None, :, 0], pts[:, None, 1] - b.position[None, :, 1])
    z_ok = (pts[:, None, 2] >= b.bottom_z[None]) & (pts[:, None, 2] <= b.top_z[None])
    return ((d < b.radius[None] - 1e-3) & z_ok).any(axis=1)


def test_a_bush_hides_the_ground_behind_it():
    with Simulator("worlds/bush_field.yaml", seed=0, perception="realistic") as sim:
        w = sim.world
        # stand 6 m in front of a big bush, facing it, with no bush around the robot itself
        b = w.bushes
        stand = b.position - np.array([6.0, 0.0])
        clear = np.array([(np.hypot(*(b.position - s).T) - b.radius).min() > 2.0 for s in stand])
        bush = int(np.flatnonzero(clear)[np.argmax(b.radius[clear])])
        bx, by = b.position[bush]
        x, y, yaw = bx - 6.0, by, 0.0
        position = np.array([x, y, float(w.height_at(np.array([x, y]))) + 0.35])
        scan = sim.segmentation.camera_scan(10**9, position, _quaternion(yaw))
        origin = position + sim.segmentation.mount
        on_bush = scan.bush_index >= 0
        assert (scan.bush_index == bush).sum() > 20, "the bush in front is seen"
        assert (scan.labels[on_bush] >= 0).all() and (scan.true_labels[on_bush] == w.bushes.label).all()
        # no seen ground point has a bush between it and the camera (checked by sampling each sight line)
        ground = scan.points_world[~on_bush]
        t = np.linspace(0.02, 0.98, 60)
        line = origin[None, None, :] + (ground - origin)[:, None, :] * t[None, :, None]
        blocked = _inside_a_bush(w, line.reshape(-1, 3)).reshape(len(ground), len(t)).any(axis=1)
        assert not blocked.any(), f"{int(blocked.sum())} ground points seen through a bush"
        # and the ground straight behind that bush (within its shadow) is not seen at all
        rel = ground[:, :2] - np.array([bx, by])
        shadow = (rel[:, 0] > w.bushes.radius[bush] + 0.2) & (rel[:, 0] < 4.0) & (np.abs(rel[:, 1]) < 0.3)
        assert not shadow.any()
        targets = sim.segmentation.camera_targets(x, y, yaw)
        rel_t = targets - np.array([bx, by])
        assert ((rel_t[:, 0] > w.bushes.radius[bush] + 0.2) & (rel_t[:, 0] < 4.0) & (np.abs(rel_t[:, 1]) < 0.3)).any()


def test_a_crest_hides_the_dip_behind_it(tmp_path):
    cfg = load_world_config("worlds/bush_field.yaml")
    from dataclasses import replace

    hilly = replace(
        cfg,
        terrain=replace(cfg.terrain, relief_amplitude=4.0, relief_wavelength=18.0),
        bushes=replace(cfg.bushes, density=0.0),
    )
    with Simulator(hilly, seed=1, perception="realistic") as sim:
        w = sim.world
        hidden_total = 0
        for x, y, yaw in [(20.0, 20.0, 0.0), (30.0, 15.0, 1.5), (15.0, 30.0, -2.0), (35.0, 35.0, 3.0)]:
            position = np.array([x, y, float(w.height_at(np.array([x, y]))) + 0.35])
            scan = sim.segmentation.camera_scan(10**9, position, _quaternion(yaw))
            origin = position + np.array([math.cos(yaw), math.sin(yaw), 0.0]) * 0.4 + np.array([0, 0, 1.0])
            pts = scan.points_world
            t = np.linspace(0.02, 0.95, 80)
            line = origin[None, None, :] + (pts - origin)[:, None, :] * t[None, :, None]
            below = line[..., 2] < w.height_at(line[..., :2]) - 0.05
            assert not below.any(axis=1).any(), "a seen point lies behind the terrain"
            # the samples that were not reached are hidden behind a crest: their sight line dips under ground
            targets = sim.segmentation.camera_targets(x, y, yaw)
            hidden_total += len(targets) - len(scan)
        assert hidden_total > 200, "this hilly world hides some ground"


def test_measured_accuracy_by_range_follows_the_configured_model():
    m = measure_perception("worlds/default.yaml", scans=60, seed=3, gap_s=20.0)
    assert [row["range_m"] for row in m.accuracy_by_range] == sorted(row["range_m"] for row in m.accuracy_by_range)
    for row in m.accuracy_by_range:
        if row["points"] < 3000:
            continue
        # errors come in patches, so 60 scans hold far fewer independent draws than points: the interval is
        # a bootstrap over poses, and the configured accuracy must lie in it
        low, high = row["accuracy_ci95"]
        assert low - 0.005 <= row["configured"] <= high + 0.005 and high - low < 0.12, row
    near, far = m.accuracy_by_range[0], m.accuracy_by_range[-2]
    assert near["accuracy"] > far["accuracy"] + 0.1  # it does fall with range
    dirt, vegetation = m.classes.index("dirt"), m.classes.index("vegetation")
    assert m.confusion[vegetation][dirt] > m.confusion[dirt][vegetation] > 0.02  # the dangerous error is there


def test_the_latent_field_is_uniform_through_phi_and_correlated_as_configured():
    rng = np.random.default_rng(0)
    field = CorrelatedErrorField((60.0, 60.0), length_m=3.0, time_s=2.0, resolution=1.0, rng=rng)
    xy = rng.uniform(5, 55, (4000, 2))
    draws, shifted_1, shifted_6, later = [], [], [], []
    for k in range(60):
        field.advance(k * 20 * 10**9)  # 20 s apart: independent realisations (ρ = e^-10)
        draws.append(field.at(xy))
        shifted_1.append(field.at(xy + np.array([1.0, 0.0])))
        shifted_6.append(field.at(xy + np.array([0.0, 6.0])))
        t = k * 20 * 10**9
        field.advance(t + 2 * 10**9)  # one time constant later
        later.append(field.at(xy))
    g, g1, g6, g_later = (np.concatenate(v) for v in (draws, shifted_1, shifted_6, later))
    assert abs(g.mean()) < 0.05 and abs(g.std() - 1.0) < 0.05
    u = normal_cdf(g)
    for e in (0.05, 0.3):
        assert abs((u < e).mean() - e) < 0.02
    # Gaussian kernel of std L: corr(d) = exp(-d² / (4 L²)); AR(1): corr(Δt) = exp(-Δt / τ)
    assert abs(np.corrcoef(g, g1)[0, 1] - math.exp(-1 / 36)) < 0.03
    assert abs(np.corrcoef(g, g6)[0, 1] - math.exp(-36 / 36)) < 0.05
    assert abs(np.corrcoef(g, g_later)[0, 1] - math.exp(-1.0)) < 0.05


def test_errors_are_consistent_over_a_patch_not_per_point():
    """Misreads cluster: a point next to a misread point is far likelier misread than the base rate."""
    with Simulator("worlds/default.yaml", seed=0, perception="realistic") as sim:
        pairs_same, base = [], []
        for k in range(20):
            position = np.array([80.0 + k, 30.0, 0.6])
            scan = sim.segmentation.camera_scan((k + 1) * 30 * 10**9, position, _quaternion(0.3 * k))
            wrong = scan.labels != scan.true_labels
            order = np.lexsort((scan.points_world[:, 1], scan.points_world[:, 0]))
            neighbour_wrong = wrong[order][1:][wrong[order][:-1]]
            pairs_same.append(neighbour_wrong.mean() if neighbour_wrong.size else np.nan)
            base.append(wrong.mean())
        assert np.nanmean(pairs_same) > 2 * np.mean(base)


def test_probabilities_calibrated_and_overconfident_by_hand():
    cfg = SegmentationConfig(error_scale={"vegetation": 1.2, "dirt": 0.8})
    model = ErrorModel.from_config(cfg, ["dirt", "vegetation"])
    r = np.array([2.0, 25.0, 13.5])
    a = 0.95 + (r - 2.0) / 23.0 * (0.70 - 0.95)
    np.testing.assert_allclose(model.accuracy(r), a)
    e_dirt, e_veg = 0.8 * (1 - a), 1.2 * (1 - a)
    reported = np.array([0, 1, 0])
    probs = model.probabilities(reported, r)
    # read dirt: P(true dirt) ∝ 1 − e_dirt, P(true vegetation) ∝ e_veg (uniform prior)
    p_dirt_given_dirt = (1 - e_dirt) / ((1 - e_dirt) + e_veg)
    p_veg_given_veg = (1 - e_veg) / ((1 - e_veg) + e_dirt)
    np.testing.assert_allclose(probs[0], [p_dirt_given_dirt[0], 1 - p_dirt_given_dirt[0]], rtol=1e-5)
    np.testing.assert_allclose(probs[1], [1 - p_veg_given_veg[1], p_veg_given_veg[1]], rtol=1e-5)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, rtol=1e-6)
    over = ErrorModel.from_config(
        SegmentationConfig(calibration="overconfident", overconfidence=0.2), ["dirt", "vegetation"]
    )
    probs_over = over.probabilities(reported, r)
    np.testing.assert_allclose(
        1 - probs_over[np.arange(3), reported], 0.2 * (1 - probs[np.arange(3), reported]), rtol=1e-5
    )
    # confusion at 25 m: rows sum to 1, vegetation → dirt at 1.2·0.3
    m25 = model.confusion_at(25.0)
    np.testing.assert_allclose(m25.sum(axis=1), 1.0)
    assert math.isclose(m25[1, 0], 1.2 * 0.30, rel_tol=1e-9) and math.isclose(m25[0, 1], 0.8 * 0.30, rel_tol=1e-9)
    # a class missing from the confusion table errs uniformly to the others
    three = ErrorModel.from_config(SegmentationConfig(confusion={}), ["dirt", "vegetation", "mud"])
    np.testing.assert_allclose(three.confusion, [[0, 0.5, 0.5], [0.5, 0, 0.5], [0.5, 0.5, 0]])


def test_same_seed_same_scans_other_seed_other_errors():
    def scans(seed: int):
        with Simulator("worlds/default.yaml", seed=seed, perception="realistic", pose=(80.0, 30.0, 0.5)) as sim:
            out = sim.step(1.0, command=(4.0, 4.0))
            return out.scans

    a, b, c = scans(4), scans(4), scans(5)
    assert len(a) == len(b) == 10 and [s.view for s in a[:2]] == ["camera", "lidar"]
    for x, y in zip(a, b):
        assert np.array_equal(x.points_base, y.points_base) and np.array_equal(x.probabilities, y.probabilities)
    assert any(not np.array_equal(x.labels, y.labels) for x, y in zip(a, c) if len(x) == len(y)) or len(a[0]) != len(
        c[0]
    )


def test_ideal_perception_is_the_patch():
    with Simulator("worlds/default.yaml", seed=2, perception="ideal", pose=(70.0, 20.0, 0.0)) as ideal:
        with Simulator("worlds/default.yaml", seed=2, perception="patch", pose=(70.0, 20.0, 0.0)) as patch:
            a, b = ideal.step(0.5, command=(3.0, 3.5)), patch.step(0.5, command=(3.0, 3.5))
    assert [s.source for s in a.scans] == ["patch"] * len(b.scans)
    for x, y in zip(a.scans, b.scans):
        assert np.array_equal(x.points_base, y.points_base) and np.array_equal(x.labels, y.labels)
    assert np.array_equal(a.ground_truth[-1].position, b.ground_truth[-1].position)


def test_bad_error_model_config_names_the_field():
    from sim.config import load_vehicle_config

    with pytest.raises(ConfigError, match="confusion.vegetation.dirt"):
        load_vehicle_config(overrides={"sensors.segmentation.confusion": {"vegetation": {"dirt": -1.0}}})
    with pytest.raises(ConfigError, match="range_far"):
        load_vehicle_config(overrides={"sensors.segmentation.range_far": 1.0})
