"""Tests of the built-in generator (``s2c synth``): formats, determinism, body physics, words."""

from __future__ import annotations

import hashlib
import json
import pickle
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh

from sketch2colab.datasets.anchors import mesh_anchors
from sketch2colab.datasets.errors import ConfigError, InputFormatError
from sketch2colab.datasets.motion import ObjectAsset
from sketch2colab.datasets.rotations import A2R, R2six
from sketch2colab.datasets.skeleton import BONES, bone_lengths
from sketch2colab.datasets.synth.animate import animate_scene
from sketch2colab.datasets.synth.body import BodyShape, two_bone_ik
from sketch2colab.datasets.synth.gait import FootGeometry, _heel_pivot_toe, plan_footsteps
from sketch2colab.datasets.synth.generate import SynthConfig, core4d_scenario, run
from sketch2colab.datasets.synth.meshes import grip_frames, make_object, push_frames
from sketch2colab.datasets.synth.obstacle import Obstacle
from sketch2colab.datasets.synth.paths import compose_planar, cruise, keyframe_track
from sketch2colab.datasets.synth.phase_labels import (PHASE_STATES, phases_from_weights,
                                                      read_phase_labels)
from sketch2colab.datasets.synth.scenarios import (MAX_DURATION, MIN_DURATION, OBJECT_SCENARIOS,
                                                   PERSON_SCENARIOS, object_scene, person_scene)
from sketch2colab.datasets.synth.writers import Z_UP_TO_Y_UP, npz_dict_bytes
from sketch2colab.pipelines.cli import main

PERSON_KEYS = {"betas", "global_orient", "transl", "body_pose", "left_hand_pose",
               "right_hand_pose", "joints"}
CLASSES = {"move1", "move2", "raise", "rot", "pass1", "pass2", "join", "leave", "other"}
CATEGORIES = ("box", "chair", "barrel")


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth")
    run(SynthConfig(clips=8, seed=3, format="both"), out)
    return out


def _core4d_sequences(root: Path) -> list[Path]:
    return sorted((root / "core4d" / "human_object_motions").glob("*/*"))


def _load_person(path: Path) -> dict:
    return np.load(path, allow_pickle=True)["arr_0"].item()


def _stance_speed(positions: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal speed and a data-derived stance mask of the toe joints, (N-1, 2) each: a toe
    is planted where it is within 5 mm of its lowest height and not moving up or down."""
    feet = positions[:, [10, 11]]  # (N, 2, 3)
    vel = np.diff(feet, axis=0) * fps
    low = feet[..., 1] < feet[..., 1].min(axis=0) + 0.005
    stance = low[1:] & low[:-1] & (np.abs(vel[..., 1]) < 0.05)
    return np.linalg.norm(vel[..., [0, 2]], axis=-1), stance


def _hash_tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


# --- small pieces, hand-computed -------------------------------------------------------------

def test_two_bone_ik_hand_computed():
    mid, end = two_bone_ik(np.zeros(3), np.array([1.2, 0.0, 0.0]), 1.0, 1.0,
                           np.array([0.0, 1.0, 0.0]))
    # a = (1 - 1 + 1.44) / 2.4 = 0.6 along the target, b = sqrt(1 - 0.36) = 0.8 towards the pole
    np.testing.assert_allclose(mid, [0.6, 0.8, 0.0], atol=1e-9)
    np.testing.assert_allclose(end, [1.2, 0.0, 0.0], atol=1e-9)
    mid, end = two_bone_ik(np.zeros(3), np.array([0.0, 0.0, 5.0]), 1.0, 0.5,
                           np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(end, [0.0, 0.0, 1.5], atol=1e-6)  # out of reach: fully extended


def test_cruise_profile_and_keyframes():
    u = np.linspace(0.0, 1.0, 1001)
    s = cruise(u, ramp=0.3)
    assert s[0] == 0.0 and abs(s[-1] - 1.0) < 1e-12 and abs(s[500] - 0.5) < 1e-12
    assert np.all(np.diff(s) >= 0.0)
    np.testing.assert_allclose(np.diff(s)[495] * 1000, 1.0 / 0.7, rtol=1e-6)  # cruising speed
    track = keyframe_track(np.array([1.0, 3.0]), np.array([[0.0], [2.0]]),
                           np.array([0.0, 1.0, 2.0, 3.0, 4.0]))
    np.testing.assert_allclose(track[:, 0], [0.0, 0.0, 1.0, 2.0, 2.0])


def test_compose_planar_hand_computed():
    world = compose_planar(np.array([1.0, 2.0, np.pi / 2]), np.array([1.0, 0.0, 0.0]))
    # yaw_rotation(pi/2) maps +X to -Z: (1, 2) + (0, -1)
    np.testing.assert_allclose(world, [1.0, 1.0, np.pi / 2], atol=1e-12)


def test_heel_pivot_hand_computed():
    geo = FootGeometry(toe_to_ankle=np.zeros((2, 3)), toe_height=0.03, heel_back=0.17)
    flat = _heel_pivot_toe(np.array([1.0, 2.0, 0.0]), np.array([0.0]), geo)
    np.testing.assert_allclose(flat, [[1.0, 0.03, 2.0]], atol=1e-12)
    # toes up by 0.3 rad about the heel at z = 2 - 0.17: T = heel + R_x(-0.3) (0, 0.03, 0.17)
    up = _heel_pivot_toe(np.array([1.0, 2.0, 0.0]), np.array([0.3]), geo)
    c, s = np.cos(0.3), np.sin(0.3)
    np.testing.assert_allclose(up, [[1.0, 0.03 * c + 0.17 * s, 2.0 - 0.17 + 0.17 * c - 0.03 * s]],
                               atol=1e-12)


def test_body_proportions_keep_bone_directions():
    shape = BodyShape(1.05, legs=0.95, arms=1.04, shoulders=0.93, torso=1.02, hips=1.07)
    base = BodyShape(1.0).offsets
    for joint in range(1, 22):
        cos = shape.offsets[joint] @ base[joint] / (np.linalg.norm(shape.offsets[joint])
                                                    * np.linalg.norm(base[joint]))
        assert cos > 1 - 1e-12
    np.testing.assert_allclose(np.linalg.norm(shape.offsets[18]), 1.05 * 1.04 * np.linalg.norm(base[18]))


def test_footsteps_walk_roll_and_plant():
    """A 2 m walk: the toe joint never moves while planted, lifts >= 6 cm while the foot moves
    faster than 0.5 m/s, the heel rises before lift-off and the toes bend then."""
    fps, shape = 30.0, BodyShape(1.0)
    times = np.arange(150) / fps
    root = np.zeros((150, 3))
    root[:, 1] = keyframe_track(np.array([0.5, 3.5]), np.array([[0.0], [2.0]]), times)[:, 0]
    stance = np.zeros((2, 150, 3))
    stance[:, :, :2] = shape.toe_rest[:, None]
    plan = plan_footsteps(root, stance, times, shape.foot, 0.6)
    for f in range(2):
        toe = plan.toes[f]
        planted = plan.stance[f, 1:] & plan.stance[f, :-1]
        np.testing.assert_allclose(np.diff(toe, axis=0)[planted], 0.0, atol=1e-12)
        speed = np.linalg.norm(np.diff(toe[:, [0, 2]], axis=0), axis=-1) * fps
        assert (toe[1:, 1][speed > 0.5] - shape.foot.toe_height).min() > 0.05
        assert plan.toe_bend[f].max() > 0.3  # heel-off happened
        np.testing.assert_allclose(toe[-1, [0, 2]], [shape.toe_rest[f, 0], 2.0 + shape.toe_rest[f, 1]],
                                   atol=1e-9)


def test_phases_from_weights():
    weights = np.array([[0.0, 0.5, 1.0, 1.0, 0.0], [0.0, 0.0, 0.2, 1.0, 0.3]])
    assert phases_from_weights(weights).tolist() == [0, 1, 2, 2, 1]
    assert PHASE_STATES == ("approach", "contact", "hold")


@pytest.mark.parametrize("content, message", [
    ("{", "not a phase-label file"),
    ('{"states": ["approach", "contact", "hold"], "person1": [0, 1]}', "'person2'"),
    ('{"states": ["a", "b"], "person1": [0], "person2": [0]}', "states"),
    ('{"states": ["approach", "contact", "hold"], "person1": [0, 1], "person2": [0]}',
     "mismatched lengths or bad values"),
    ('{"states": ["approach", "contact", "hold"], "person1": [3], "person2": [0]}',
     "mismatched lengths or bad values"),
])
def test_malformed_phase_labels(tmp_path, content, message):
    path = tmp_path / "phase_labels.json"
    path.write_text(content)
    with pytest.raises(InputFormatError, match=message) as err:
        read_phase_labels(path)
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)


def test_npz_dict_round_trip(tmp_path):
    data = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "b": np.zeros(2)}
    (tmp_path / "x.npz").write_bytes(npz_dict_bytes(data))
    back = np.load(tmp_path / "x.npz", allow_pickle=True)["arr_0"].item()
    assert set(back) == {"a", "b"}
    np.testing.assert_array_equal(back["a"], data["a"])


def test_bad_config():
    with pytest.raises(ConfigError, match="clips must be"):
        SynthConfig(clips=0)
    with pytest.raises(ConfigError, match="format must be"):
        SynthConfig(format="bvh")


def test_grips_at_handle_anchors_and_push_faces():
    for category in CATEGORIES:
        asset = make_object(category, f"{category}001", np.random.default_rng(1))
        mesh = trimesh.Trimesh(asset.vertices, asset.faces, process=False)
        for end, grip in enumerate(grip_frames(asset)):
            handle = asset.anchors[8 + end]
            # one-handed grip sits just outside the handle anchor, both wrists at its height
            assert 0.03 < np.linalg.norm(grip.wrists[2] - handle) < 0.05
            np.testing.assert_allclose(grip.wrists[:, 1], handle[1], atol=1e-6)
        for face in push_frames(asset):  # palms 4 cm off the surface, facing it
            _, dist, _ = trimesh.proximity.closest_point(mesh, face.wrists)
            assert np.all(dist < 0.06) and np.all(dist > 0.02)
        assert abs(asset.anchors[8, 1]) < 0.05  # handles at mid-height (canonical centre)


def test_object_labels_use_core4d_classes():
    for name in OBJECT_SCENARIOS:
        asset = make_object("box", "box001", np.random.default_rng(0))
        label = object_scene(name, np.random.default_rng(0), 15.0, asset).action
        assert re.fullmatch(r"[a-z0-9]+_[a-z0-9_]+", label) and label.split("_")[0] in CLASSES
        assert f"_{name}_box_" in label


# --- motion properties, on the in-memory scenes ----------------------------------------------

@pytest.fixture(scope="module")
def scenes():
    out = []
    for k, name in enumerate(OBJECT_SCENARIOS):
        rng = np.random.default_rng(100 + k)
        asset = make_object(CATEGORIES[k % 3], "obj001", rng)
        out.append(animate_scene(object_scene(name, rng, 15.0, asset)))
    for k, name in enumerate(PERSON_SCENARIOS):
        out.append(animate_scene(person_scene(name, np.random.default_rng(200 + k), 30.0)))
    return out


def test_scene_counts():
    assert len(OBJECT_SCENARIOS) >= 15 and len(PERSON_SCENARIOS) >= 15
    assert len(set(OBJECT_SCENARIOS)) == len(OBJECT_SCENARIOS)


def test_planted_feet_do_not_slide(scenes):
    for scene in scenes:
        fps = scene.script.fps
        for body, plan in zip(scene.bodies, scene.plans):
            speed, stance = _stance_speed(body.positions, fps)
            assert stance.mean() > 0.3, scene.script.scenario
            assert speed[stance].max() < 0.02, scene.script.scenario
            planned = plan.stance.T[1:] & plan.stance.T[:-1]
            assert speed[planned].max() < 0.02, scene.script.scenario
        for body, person in zip(scene.bodies, scene.script.people):
            # no gliding: where the pelvis path travels, the feet step along
            pelvis = np.linalg.norm(np.diff(person.root[:, :2], axis=0), axis=-1).sum()
            toes = np.linalg.norm(np.diff(body.positions[:, [10, 11]][..., [0, 2]], axis=0),
                                  axis=-1).sum(0).mean()
            assert toes > 0.6 * pelvis - 0.1, scene.script.scenario


def test_hands_on_targets_while_held(scenes):
    for scene in scenes:
        for person, body in zip(scene.script.people, scene.bodies):
            for hand, joint in ((0, 20), (1, 21)):
                held = person.weights[hand] >= 1.0 - 1e-9
                if held.any():
                    err = np.linalg.norm(body.positions[held, joint] - person.targets[hand, held], axis=-1)
                    assert err.max() < 0.02, scene.script.scenario


def test_obstacle_clearance_hand_computed():
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    turn = np.eye(4)
    turn[:3, :3] = A2R(np.array([0.0, np.pi / 2, 0.0]))  # +90° about Y: object x -> world -z
    turn[:3, 3] = (2.0, 0.0, 0.0)
    shift = np.eye(4)
    shift[:3, 3] = (2.0, 0.0, 0.0)
    ob = Obstacle(box, np.stack([shift, turn]))
    points = np.array([[2.0, 0.0, 0.0], [3.0, 0.0, 0.0], [2.2, 0.3, 0.0], [10.0, 0.0, 0.0],
                       [2.0, 3.0, 4.0]])
    for frame in (0, 1):  # a cube turned about Y is the same cube
        np.testing.assert_allclose(ob.clearance(points, np.full(5, frame)), [-0.5, 0.5, -0.2, 7.5, np.hypot(2.5, 3.5)],
                                   atol=1e-9)
    flat = Obstacle(trimesh.creation.box(extents=(2.0, 1.0, 1.0)), np.stack([shift, turn]))
    # a 2 m bar along object x lies along world z at frame 1: (2, 0, 1.2) is 0.2 m past its end
    np.testing.assert_allclose(flat.clearance(np.array([[2.0, 0.0, 1.2]]), np.array([1])), [0.2], atol=1e-9)
    np.testing.assert_allclose(flat.clearance(np.array([[2.0, 0.0, 1.2]]), np.array([0])), [0.7], atol=1e-9)


def test_upper_body_stays_out_of_the_object(scenes):
    """A person reaching low for the object squat-lifts instead of stooping over it (body.py
    steps 2 and 5): chest, neck and head stay out of it, up to a few cm at the neck where the
    squat would leave the hands short (carrying or setting down a box held at its ends).
    Before the squat lift, 8 of these 16 scenarios put the head 88-171 mm inside the object."""
    for scene in scenes[:len(OBJECT_SCENARIOS)]:
        ob = Obstacle.from_asset(scene.script.asset, scene.script.object_transforms)
        for body in scene.bodies:
            pos = body.positions[:, [9, 12, 15]]  # spine3, neck, head
            gap = ob.clearance(pos, np.arange(len(pos))[:, None])
            assert gap.min() > -0.05, (scene.script.scenario, float(gap.min()))


def test_object_rigid_in_hands_and_resting_otherwise(scenes):
    for scene in scenes[:len(OBJECT_SCENARIOS)]:
        transforms = scene.script.object_transforms
        held = (scene.phases == 2).any(0)
        verts = scene.script.asset.vertices.astype(np.float64)
        lowest = (np.einsum("nij,vj->nvi", transforms[:, :3, :3], verts)[..., 1].min(1)
                  + transforms[:, 1, 3])
        support = scene.script.support_height
        on_support = np.isclose(lowest, 0.0, atol=1e-6) | np.isclose(lowest, support, atol=1e-6)
        assert on_support[~held].all(), scene.script.scenario
        moved = np.abs(np.diff(transforms[:, :3, 3], axis=0)).max(1) > 1e-9
        assert not np.any(moved & ~(held[1:] & held[:-1])), scene.script.scenario
        assert moved.any()
        for person, body in zip(scene.script.people, scene.bodies):
            for hand, joint in ((0, 20), (1, 21)):
                grip = person.weights[hand] >= 1.0 - 1e-9
                if grip.sum() < 2:
                    continue
                rel = np.einsum("nji,nj->ni", transforms[grip, :3, :3],
                                body.positions[grip, joint] - transforms[grip, :3, 3])
                assert np.ptp(rel, axis=0).max() < 0.02  # fixed point in the object frame


def test_scripts_keep_duration_and_object_rules_over_many_draws():
    """Scripts only (no animation), 8 draws per scene: 8-12 s long, and on the frame grid
    the object moves only between two frames that both have some hand at weight 1."""
    asset = make_object("chair", "chair001", np.random.default_rng(0))
    for name in OBJECT_SCENARIOS:
        for seed in range(8):
            script = object_scene(name, np.random.default_rng(seed), 15.0, asset)
            transforms = script.object_transforms
            assert MIN_DURATION * 15 <= len(transforms) <= MAX_DURATION * 15, (name, seed)
            held = np.stack([phases_from_weights(p.weights) for p in script.people]).max(0) == 2
            moved = np.abs(np.diff(transforms[:, :3, 3], axis=0)).max(1) > 1e-9
            assert not np.any(moved & ~(held[1:] & held[:-1])), (name, seed)
    for name in PERSON_SCENARIOS:
        for seed in range(8):
            frames = len(person_scene(name, np.random.default_rng(seed), 30.0).people[0].root)
            assert MIN_DURATION * 30 <= frames <= MAX_DURATION * 30, (name, seed, frames)


def _jitter(positions: np.ndarray, fps: float) -> float:
    """Median over joints and axes of the RMS joint velocity above 8 Hz (5 Hz at 15 fps), m/s:
    jitter adds it to every channel, smooth motion keeps it to its few fast moments."""
    v = np.diff(positions, axis=0) * fps
    spectrum = np.fft.rfft(v - v.mean(0), axis=0)
    spectrum[np.fft.rfftfreq(len(v), 1 / fps) <= (8.0 if fps >= 30 else 5.0)] = 0
    return float(np.median(np.sqrt((np.fft.irfft(spectrum, n=len(v), axis=0) ** 2).mean(0))))


def test_bone_lengths_constant_and_motion_smooth(scenes):
    """Constant bones; no jitter: the high-frequency velocity of a typical channel stays below
    4 cm/s, where 3 mm of added noise already exceeds it (checked on the same motion)."""
    noise = np.random.default_rng(0)
    for scene in scenes:
        fps = scene.script.fps
        for body in scene.bodies:
            assert np.ptp(bone_lengths(body.positions), axis=0).max() < 1e-6
            assert _jitter(body.positions, fps) < 0.04, scene.script.scenario
            noisy = body.positions + noise.normal(0.0, 0.003, body.positions.shape)
            assert _jitter(noisy, fps) > 0.04


def test_every_local_rotation_varies_and_shoulders_untwisted(scenes):
    """No frozen joints: every 6D channel of joints 1-21 varies (std > 1e-3) over the person
    scenes; hanging arms carry no twist (the shoulder's 6D R21 stays near 0, issue 12)."""
    six = np.concatenate([R2six(b.local_rotations[:, 1:]) for s in scenes[len(OBJECT_SCENARIOS):]
                          for b in s.bodies])  # (T, 21, 6)
    assert six.std(axis=0).min() > 1e-3
    for shoulder in (15, 16):
        assert abs(np.median(six[:, shoulder, 5])) < 0.3 and np.median(six[:, shoulder, 3]) > 0.0


def test_texts_fill_every_slot_and_vary():
    lines = set()
    for name in PERSON_SCENARIOS:
        for seed in range(6):
            texts = person_scene(name, np.random.default_rng(seed), 30.0).texts
            assert len(texts) == 3 and len(set(texts)) == 3
            assert all("{" not in t and "}" not in t and t == t.strip() for t in texts), texts
            lines.update(texts)
    assert len(lines) >= 6 * len(PERSON_SCENARIOS)


# --- on-disk formats -------------------------------------------------------------------------

def test_core4d_format(synth_root):
    root = synth_root / "core4d"
    sequences = _core4d_sequences(synth_root)
    assert len(sequences) == 8
    labels = json.loads((root / "action_labels.json").read_text())
    listed = sum((json.loads((root / f).read_text()) for f in (
        "train_sequence_names.json", "test_sequence_names_seen_obj.json",
        "test_sequence_names_unseen_obj.json")), [])
    assert sorted(listed) == sorted(f"{p.parent.name}.{p.name}" for p in sequences)
    for folder in sequences:
        key = f"{folder.parent.name}/{folder.name}"
        assert labels[key].split("_")[0] in CLASSES
        poses = np.load(folder / "smooth_objposes.npy")
        assert poses.dtype == np.float64 and poses.shape[1:] == (4, 4)
        n = len(poses)
        assert 120 <= n <= 180  # 8-12 s at 15 fps
        for person in (1, 2):
            data = _load_person(folder / f"person{person}_poses.npz")
            assert PERSON_KEYS <= set(data) <= PERSON_KEYS | {"expression"}
            shapes = {"betas": (n, 10), "global_orient": (n, 3), "transl": (n, 3),
                      "body_pose": (n, 21, 3), "left_hand_pose": (n, 12),
                      "right_hand_pose": (n, 12), "joints": (n, 127, 3), "expression": (n, 10)}
            for k, v in data.items():
                assert v.shape == shapes[k] and v.dtype == np.float32, k
            np.testing.assert_allclose(data["joints"][:, 0], data["transl"], atol=1e-5)
        meta = json.loads((folder / "object_metadata.json").read_text())
        assert set(meta) == {"obj_name", "obj_model_path"}
        name = meta["obj_name"].lower()
        assert (root / "object_models" / name[:-3] / f"{name}_m.obj").is_file()
        assert read_phase_labels(folder / "phase_labels.json").shape == (2, n)
    spelled = [json.loads((f / "object_metadata.json").read_text())["obj_name"] for f in sequences]
    assert any(s != s.lower() for s in spelled) and any(s == s.lower() for s in spelled)


def _asset_from_files(root: Path, folder: Path) -> ObjectAsset:
    name = json.loads((folder / "object_metadata.json").read_text())["obj_name"].lower()
    mesh = trimesh.load(root / "object_models" / name[:-3] / f"{name}_m.obj", process=False)
    return ObjectAsset(name=name, category=name[:-3], vertices=mesh.vertices, faces=mesh.faces,
                       anchors=mesh_anchors(mesh.vertices, mesh.faces))


def test_core4d_files_physics(synth_root):
    """Planted feet, a hand on the object's surface and fixed to it while held, the object at
    rest when not held, read back from the files."""
    root = synth_root / "core4d"
    for index, folder in enumerate(_core4d_sequences(synth_root)):
        asset = _asset_from_files(root, folder)
        mesh = trimesh.Trimesh(asset.vertices, asset.faces, process=False)
        poses = np.load(folder / "smooth_objposes.npy")
        phases = read_phase_labels(folder / "phase_labels.json")
        free = ~(phases == 2).any(0)
        assert np.abs(np.diff(poses[:, :3, 3], axis=0))[free[1:] & free[:-1]].max(initial=0) < 1e-9
        lowest = (np.einsum("nij,vj->nvi", poses[:, :3, :3], asset.vertices)[..., 1].min(1)
                  + poses[:, 1, 3])
        if core4d_scenario(index) not in ("onto_surface", "take_down"):
            np.testing.assert_allclose(lowest[free], 0.0, atol=1e-4)
        for person in (1, 2):
            joints = _load_person(folder / f"person{person}_poses.npz")["joints"][:, :22]
            speed, stance = _stance_speed(joints.astype(np.float64), 15.0)
            assert stance.any() and speed[stance].max() < 0.02
            assert np.ptp(bone_lengths(joints), axis=0).max() < 1e-4
            hold = phases[person - 1] == 2
            local = np.einsum("nji,nkj->nki", poses[hold, :3, :3],
                              joints[hold][:, [20, 21]] - poses[hold, None, :3, 3])  # (K, 2, 3)
            _, dist, _ = trimesh.proximity.closest_point(mesh, local.reshape(-1, 3))
            assert dist.reshape(-1, 2).min(axis=1).max(initial=0) < 0.06  # a palm on the object


def test_interhuman_format(synth_root):
    root = synth_root / "interhuman"
    ids = sorted(p.stem for p in (root / "motions_processed" / "person1").glob("*.npy"))
    assert ids == sorted(str(i) for i in range(1, 9))
    splits = {s: (root / f"{s}.txt").read_text().split() for s in ("train", "val", "test")}
    assert sorted(sum(splits.values(), [])) == ids and all(splits.values())
    ignored = (root / "ignore_list.txt").read_text().split()
    assert ignored and all((root / "motions_processed" / "person1" / f"{i}.npy").is_file()
                           for i in ignored)
    for seq_id in ids:
        raw = pickle.loads((root / "motions" / f"{seq_id}.pkl").read_bytes())
        lines = (root / "annots" / f"{seq_id}.txt").read_text().splitlines()
        assert len(lines) == 3 and all(lines)
        for person in (1, 2):
            motion = np.load(root / "motions_processed" / f"person{person}" / f"{seq_id}.npy")
            assert motion.dtype == np.float32 and motion.shape[1] == 492
            assert 240 <= len(motion) <= 360  # 8-12 s at 30 fps
            entry = raw[f"person{person}"]
            assert entry["trans"].shape == (len(motion), 3) and entry["betas"].shape == (10,)
            assert entry["pose_body"].shape == (len(motion), 63)
            local = A2R(entry["pose_body"].reshape(-1, 21, 3).astype(np.float64))
            np.testing.assert_allclose(motion[:, 186:312], R2six(local).reshape(-1, 126), atol=1e-5)
            z_up = motion[:, :186].reshape(-1, 62, 3)
            assert 0.0 < z_up[:, :22, 2].min() < 0.05  # Z up; the toe joints 2-4 cm above the floor
            y_up = z_up[:, :22] @ Z_UP_TO_Y_UP.T
            speed, stance = _stance_speed(y_up.astype(np.float64), 30.0)
            assert stance.any() and speed[stance].max() < 0.02
        assert read_phase_labels(root / "phase_labels" / f"{seq_id}.json").shape[1] == len(motion)


def test_same_seed_same_bytes(tmp_path):
    for name, seed in (("a", 5), ("b", 5), ("c", 6)):
        run(SynthConfig(clips=2, seed=seed), tmp_path / name)
    first, second, other = (_hash_tree(tmp_path / n) for n in "abc")
    assert first == second and len(first) > 20
    assert first != other


def test_cli_end_to_end(tmp_path, capsys):
    assert main(["synth", "--out", str(tmp_path), "--clips", "2", "--format", "interhuman"]) == 0
    assert "wrote" in capsys.readouterr().out
    assert (tmp_path / "interhuman" / "train.txt").is_file() and not (tmp_path / "core4d").exists()
    assert main(["synth", "--out", str(tmp_path), "--clips", "0"]) == 2
    assert "clips must be" in capsys.readouterr().err


# --- the real loaders read the output --------------------------------------------------------

def _bones_agree(positions: np.ndarray, six: np.ndarray) -> None:
    """Each bone points where its parent's global rotation sends the rest offset."""
    from sketch2colab.datasets.rotations import six2R
    from sketch2colab.datasets.skeleton import REST_OFFSETS
    rot = six2R(six.astype(np.float64))
    for parent, child in BONES:
        bone = positions[..., child, :] - positions[..., parent, :]
        rest = np.einsum("...ij,j->...i", rot[..., parent, :, :], REST_OFFSETS[child])
        cos = (bone * rest).sum(-1) / np.linalg.norm(bone, axis=-1) / np.linalg.norm(rest, axis=-1)
        assert cos.min() > 0.999, (parent, child)


def test_real_loaders_read_the_output(synth_root):
    core4d = pytest.importorskip("sketch2colab.datasets.core4d")
    interhuman = pytest.importorskip("sketch2colab.datasets.interhuman")
    for mode in ("paper", "official"):
        source = core4d.Core4DSource(synth_root / "core4d", split_mode=mode)
        assert len(source.sequence_ids()) == 8 and not source.scan_skips()
    clip = source.load_sequence(source.sequence_ids()[0])
    assert clip.num_humans == 2 and clip.num_objects == 1 and clip.fps == 15.0
    _bones_agree(clip.positions, clip.rotations_6d)
    source = interhuman.InterHumanSource(synth_root / "interhuman")
    assert [s.reason for s in source.scan_skips()] == ["listed in ignore_list.txt"]
    clip = source.load_sequence(source.sequence_ids()[0])
    assert clip.num_humans == 2 and clip.fps == 30.0
    _bones_agree(clip.positions, clip.rotations_6d)
