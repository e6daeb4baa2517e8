"""Every guidance energy is lowest on the ground truth (issue 15's property test).

On the built-in generator's clips (``s2c synth`` -> ``s2c ingest --clip-frames 120`` ->
storyboard synthesis, CORE4D and InterHuman formats), with the targets built by
``build_guidance_targets`` from the storyboards alone (their 3D targets as the proxies):

* clean storyboards: E(truth) ≈ 0 where the definition allows, and E(truth) < E(truth + 1 cm
  noise) on every clip;
* storyboards as drawn: E(truth) below the mean of E(truth + noise) over 8 draws, every clip.

A term that is identically 0 near the truth (spacing while people are apart, contact without
objects) cannot be strictly lower; the tests name those cases and require them to be 0.
``benchmarks/energies_ground_truth.py`` runs the same report on many more clips.
"""

import pytest
import torch

from sketch2colab.models.energies import TERM_NAMES, penetration_energy
from sketch2colab.models.energies.ground_truth import ground_truth_motion, ground_truth_report
from sketch2colab.models.energies.targets import build_guidance_targets

EXACT_ZERO = ("key_2d", "key_3d", "sp", "gnd")  # 0 on the truth up to rounding
# Clean strokes (2D) and their 3D targets are one Savitzky–Golay-smoothed track, sampled by arc
# length within a chord error of 1 px, so the truth lies about a pixel off them: small, not 0.
NEAR_ZERO = ("tr_2d", "tr_3d")
FLAT = {"core4d": ("sp",), "interhuman": ("sp", "cnt")}  # no active element near the truth


@pytest.fixture(scope="module")
def reports(ground_truth_clips):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    out = {src: ground_truth_report(clips, boards, objects or None, draws=8)
           for src, (clips, boards, objects) in ground_truth_clips.items()}
    torch.set_num_threads(threads)
    return out


def _column(values, name):
    return values[..., TERM_NAMES.index(name)]


@pytest.mark.parametrize("source", ["core4d", "interhuman"])
def test_clean_storyboards_energies_vanish_on_the_truth(reports, source):
    gt, noisy = reports[source]["clean"]["gt"], reports[source]["clean"]["noisy"][0]
    for name in EXACT_ZERO:
        assert (_column(gt, name).abs() < 1e-12).all(), (name, _column(gt, name))
    for name in NEAR_ZERO:
        assert (_column(gt, name) < _column(noisy, name) / 3).all(), name
    if source == "interhuman":  # CORE4D: test_ground_truth_penetration_is_..._overlap
        assert (_column(gt, "pen") < 1e-12).all()


@pytest.mark.parametrize("source", ["core4d", "interhuman"])
def test_clean_storyboards_truth_below_a_noisy_copy_on_every_clip(reports, source):
    gt, noisy = reports[source]["clean"]["gt"], reports[source]["clean"]["noisy"][0]
    for name in TERM_NAMES:
        a, b = _column(gt, name), _column(noisy, name)
        if name in FLAT[source]:
            assert (a == 0).all() and (b == 0).all(), name
        else:
            assert (a < b).all(), (name, a, b)


@pytest.mark.parametrize("source", ["core4d", "interhuman"])
def test_drawn_storyboards_truth_below_the_mean_of_noisy_copies(reports, source):
    gt, noisy = reports[source]["perturbed"]["gt"], reports[source]["perturbed"]["noisy"]
    mean = noisy.mean(0)
    for name in TERM_NAMES:
        a, b = _column(gt, name), _column(mean, name)
        if name in FLAT[source]:
            assert (a == 0).all() and (b == 0).all(), name
        else:
            assert (a < b).all(), (name, a, b)
    key = _column(gt, "key_2d")
    assert (key > 0).all()  # dislocated joints: the truth is no longer a zero of E_key^2D


def test_ground_truth_penetration_is_the_generators_body_object_overlap(ground_truth_clips,
                                                                          one_torch_thread):
    # against the floor and the other body the truth is exactly clear. With the object it is
    # nearly so: the generator squat-lifts rather than stooping over what it reaches for, but
    # where the squat would leave the hands short the neck comes within its capsule radius of
    # the object (benchmarks/energies_ground_truth.py: the deepest head joint 44.5 mm inside on
    # 28 clips, median E_pen(truth) 3.9e-7; before the squat lift 155.8 mm and 2.1e-5)
    clips, boards, objects = ground_truth_clips["core4d"]
    motion = ground_truth_motion(clips)
    targets = build_guidance_targets(boards, objects, [c.object_names for c in clips],
                                     dtype=torch.float64)
    without_objects = penetration_energy(motion["positions"], targets.s_3d,
                                         human_mask=targets.human_mask)
    assert (without_objects < 1e-12).all()
    with_objects = penetration_energy(motion["positions"], targets.s_3d, motion["object_poses"],
                                      targets.object_points, targets.grids, targets.object_mask,
                                      human_mask=targets.human_mask)
    assert (with_objects < 1e-5).all(), with_objects
