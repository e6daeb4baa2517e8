"""The fully guided student sampler (Algorithm S1) on tiny trained runs, end to end through the CLI:
`s2c train` vqvae -> align -> teacher -> ctmc -> surrogate -> student (naming both runs) ->
`s2c sample` (guided Heun, CTMC, B_ρ or the exact VJP, ablation switches) -> `s2c info`; and on
the same runs, one guided step from a fixed z against the same step unguided."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from factories import train_cli as _train
from sketch2colab.datasets.generated_shards import load_generation_records
from sketch2colab.datasets.motion_shards import load_motion_folder, load_motion_objects
from sketch2colab.models.sampler import MOTION_KEYS, exact_jacobian_transpose
from sketch2colab.pipelines.cli import main
from sketch2colab.pipelines.generators import load_generator
from sketch2colab.pipelines.sample_stage import sample_request
from sketch2colab.pipelines.training import harness
from sketch2colab.storyboard.shards import load_storyboard_folder

SMALL = {
    "vqvae": ["vqvae.model.width=32", "vqvae.model.latent_dim=16", "vqvae.model.codebook_sizes=[32, 32]",
              "vqvae.train.batch_size=8", "vqvae.train.warmup_steps=2", "vqvae.train.steps=3"],
    "align": ["align.model.width=32", "align.model.embed_dim=32", "align.model.heads=2", "align.train.batch_size=8",
              "align.train.steps=2"],
    "teacher": ["teacher.model.widths=[16, 24]", "teacher.model.heads=2", "teacher.model.time_dim=32",
                "teacher.model.route_dim=32", "teacher.train.batch_size=8", "teacher.train.warmup_steps=2",
                "teacher.train.steps=3"],
    "ctmc": ["ctmc.model.hidden=16", "ctmc.model.solver_steps=6", "ctmc.model.stride=3", "ctmc.train.batch_size=8",
             "ctmc.train.warmup_steps=2", "ctmc.stats_batches=2", "ctmc.train.steps=3"],
    "surrogate": ["surrogate.model.rank=4", "surrogate.model.groups=4", "surrogate.train.batch_size=4",
                  "surrogate.train.warmup_steps=2", "surrogate.num_probes=2", "surrogate.train.steps=3"],
    "student": ["student.model.widths=[16, 24]", "student.model.heads=2", "student.model.time_dim=32",
                "student.model.route_dim=32", "student.model.num_phases=3", "student.train.batch_size=8",
                "student.train.warmup_steps=2", "student.train.steps=3", "student.sampling.guidance.jacobian=surrogate"],
}
FROZEN = ("teacher", "ctmc", "surrogate", "student")  # stages that read the VQ-VAE and align runs


@pytest.fixture(scope="module")
def runs(training_chain, tmp_path_factory):
    """Every run of the chain, trained through the CLI (a handful of steps each)."""
    root = tmp_path_factory.mktemp("guided")
    data = [f"data.motion_dir={training_chain['motion']}", f"data.storyboard_dir={training_chain['storyboard']}"]
    out = {name: root / name for name in SMALL}
    status = {}
    for stage, sets in SMALL.items():
        extra = [f"{stage}.train.out_dir={out[stage]}"]
        if stage == "align":
            extra.append(f"align.vqvae_checkpoint={out['vqvae']}")
        if stage in FROZEN:
            extra += [f"{stage}.vqvae_checkpoint={out['vqvae']}", f"{stage}.align_checkpoint={out['align']}"]
        if stage == "student":
            extra += [f"student.teacher_checkpoint={out['teacher']}", f"student.ctmc_checkpoint={out['ctmc']}",
                      f"student.surrogate_checkpoint={out['surrogate']}"]
        status[stage] = _train(stage, data + sets + extra)
    return {**out, "root": root, "status": status, **training_chain}


def _sample(runs: dict, out: Path, *extra: str) -> int:
    return main(["sample", "--checkpoint", str(runs["student"]), "--storyboard", str(runs["storyboard"]),
                 "--out", str(out), "--split", "val", "--steps", "3", *extra])


def _info(folder: Path) -> dict:
    return json.loads((folder / "meta" / "info.json").read_text())["config"]


def test_chain_trains_and_samples_with_ctmc_and_surrogate(runs, capsys):
    assert all(code == 0 for code in runs["status"].values()), runs["status"]
    out = runs["root"] / "gen"
    assert _sample(runs, out) == 0
    used = _info(out)["guidance"]
    assert used["jacobian"] == "surrogate" and Path(used["surrogate_checkpoint"]) == runs["surrogate"].resolve()
    assert Path(used["ctmc_checkpoint"]) == runs["ctmc"].resolve() and used["num_states"] == 3
    assert used["contact_gate_used"] and used["eta_raw"] > 0 and used["eta_lat"] > 0
    records = list(load_generation_records(out))
    assert {r.sampler for r in records} == {"heun"} and {r.steps for r in records} == {3}
    for record in records:  # π per latent step on the simplex, written with each clip
        assert record.phase_occupancy.shape == (30, 3)
        np.testing.assert_allclose(record.phase_occupancy.sum(-1), 1.0, rtol=1e-5)
    assert all(np.isfinite(c.positions).all() for c in load_motion_folder(out))
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    assert "kind:     generated" in capsys.readouterr().out


def test_a_folder_sampled_before_raw_energy_at_resumes_as_the_state_reading(runs, capsys):
    out = runs["root"] / "gen-old-guidance"
    assert _sample(runs, out) == 0
    info_path = out / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    assert info["config"]["guidance"].pop("raw_energy_at") == "state"  # as the code before it wrote it
    info_path.write_text(json.dumps(info))
    capsys.readouterr()
    assert _sample(runs, out) == 0 and "0 shards written" in capsys.readouterr().out
    assert _sample(runs, out, "--set", "guidance.raw_energy_at=estimate") == 2  # another reading: refused


def test_ablation_switches_are_recorded_and_change_the_motion(runs):
    assert _sample(runs, runs["root"] / "gen") == 0  # the full sampler (resumed when already written)
    first = next(load_motion_folder(runs["root"] / "gen"))
    one = ("--clip", first.clip_id.split("#")[0])  # one storyboard per ablation keeps the test short
    cases = {"no-energy": ["guidance.eta_raw=0"], "no-ctmc": ["guidance.ctmc=false"],
             "no-gate": ["guidance.contact_gate=false"], "no-latent": ["guidance.eta_lat=0"],
             "exact": ["guidance.jacobian=exact"]}
    for name, sets in cases.items():
        out = runs["root"] / f"gen-{name}"
        assert _sample(runs, out, *one, *[a for s in sets for a in ("--set", s)]) == 0, name
        used = _info(out)
        assert used["sample"]["overrides"] == sets
        if name == "no-ctmc":
            assert used["guidance"]["ctmc_checkpoint"] == "" and used["guidance"]["num_states"] == 1
            assert all(r.phase_occupancy.size == 0 for r in load_generation_records(out))
        if name == "no-gate":
            assert used["guidance"]["num_states"] == 3 and not used["guidance"]["contact_gate_used"]
        if name == "exact":
            assert used["guidance"]["surrogate_checkpoint"] == ""
        if name in ("no-energy", "no-latent", "no-ctmc"):
            assert not np.array_equal(next(load_motion_folder(out)).positions, first.positions), name


def test_default_steps_follow_the_dataset(runs):
    gen = load_generator(runs["student"])
    assert gen.default_step_count("heun", "core4d") == 30 and gen.default_step_count("heun", "interhuman") == 60
    assert load_generator(runs["student"], overrides=["steps_interhuman=45"]).default_step_count("heun",
                                                                                                "interhuman") == 45


def test_sampling_errors_are_one_line(runs, capsys):
    student = runs["root"] / "student-no-surrogate"  # the same checkpoint, naming no surrogate run
    if not student.is_dir():
        shutil.copytree(harness.latest_checkpoint(runs["student"]), student)
        info = json.loads((student / "config.json").read_text())
        (student / "config.json").write_text(json.dumps({**info, "surrogate_checkpoint": ""}))
    cases = [(["--checkpoint", str(student)], "names no surrogate run"),
             (["--set", "guidance.eta_raw=-1"], "eta_raw"),
             (["--set", "guidance.warp=1"], "unknown key"),
             (["--checkpoint", str(runs["teacher"]), "--sampler", "ddim", "--set", "guidance.eta_raw=0"], "only a student")]
    for extra, message in cases:
        argv = ["sample", "--checkpoint", str(runs["student"]), "--storyboard", str(runs["storyboard"]),
                "--out", str(runs["root"] / "bad"), "--split", "val", "--steps", "3"]
        if extra[0] == "--checkpoint":
            argv[2], extra = extra[1], extra[2:]
        capsys.readouterr()
        assert main(argv + extra) == 2, extra
        err = capsys.readouterr().err.strip()
        assert err.startswith("error:") and message in err and "\n" not in err, (extra, err)


# --- one guided step from a fixed z (Algorithm S1 lines 10–15) ---------------------------------------

def _sampler(runs: dict, *overrides: str):
    """The student's Algorithm S1 on the val storyboards, and a fixed z (B, T_lat, V, d)."""
    gen = load_generator(runs["student"], overrides=list(overrides))
    refs = {c.clip_id: c for c in load_motion_folder(runs["motion"], "val")}
    boards = [sb for sb in load_storyboard_folder(runs["storyboard"], "val") if sb.clip_id in refs]
    request = sample_request(gen, [(sb, refs[sb.clip_id], 0) for sb in boards], range(len(boards)), "heun", 10,
                             objects=load_motion_objects(runs["motion"]))
    sampler = gen.build_sampler(request)
    mask = sampler.parts.entity_mask
    z = torch.randn(len(boards), *gen.latent_shape, generator=torch.Generator().manual_seed(0))
    return sampler, z * mask[:, None, :, None]


def _heun_step(sampler, z: torch.Tensor, pi: torch.Tensor, t: float, delta: float, **guidance) -> torch.Tensor:
    """Lines 14–15 from (z, t) with these η's (π held: no CTMC update in this step)."""
    sampler.config = dataclasses.replace(sampler.config, **guidance)
    t1, t0 = torch.full((z.shape[0],), t), torch.full((z.shape[0],), t - delta)
    with torch.no_grad():
        d1, _ = sampler.drift(z, t1, pi, None)
        d2, _ = sampler.drift(z - delta * d1, t0, pi, None)
    return z - delta * 0.5 * (d1 + d2)


def _raw(sampler, z: torch.Tensor, t: float, pi: torch.Tensor) -> torch.Tensor:
    p = sampler.parts
    with torch.no_grad():
        return p.raw_energy(p.decode(z, p.entity_mask), torch.full((z.shape[0],), t), pi).double()


# η's far above the defaults: the tiny decoder's ∇E is ~1e-2, and the defaults' decrease would
# sit at float32 resolution of E ≈ 10 (the sign of the step is what is tested, not its size)
ETA_RAW, ETA_LAT, T, DELTA = 50.0, 5.0, 0.5, 0.1


def test_one_guided_step_lowers_the_raw_energies_and_e_lat_exact_vjp(runs):
    sampler, z = _sampler(runs, "guidance.jacobian=exact")
    pi = torch.full((*z.shape[:2], 3), 1 / 3)
    plain = _heun_step(sampler, z, pi, T, DELTA, eta_raw=0.0, eta_lat=0.0)
    raw = _heun_step(sampler, z, pi, T, DELTA, eta_raw=ETA_RAW, eta_lat=0.0)
    lat = _heun_step(sampler, z, pi, T, DELTA, eta_raw=0.0, eta_lat=ETA_LAT)
    e_plain, e_raw = _raw(sampler, plain, T, pi), _raw(sampler, raw, T, pi)
    assert bool((e_raw < e_plain - 1e-5 * e_plain.abs()).all()), (e_raw, e_plain)  # beyond float32 noise
    lat_energy = sampler.parts.latent_energy
    with torch.no_grad():
        assert bool((lat_energy(lat) < lat_energy(plain)).all())


def test_one_guided_step_with_the_surrogate_descends_where_b_rho_is_a_descent_direction(runs):
    """u_raw = −B_ρ ∇_M E lowers E to first order iff ⟨∇_z E, B_ρ ∇_M E⟩ > 0 (B_ρ of 3 training steps
    is far from (∂D/∂z)ᵀ: benchmarks/surrogate.py measures how far)."""
    sampler, z = _sampler(runs)
    assert sampler.parts.decode_without_graph  # the surrogate route builds no decoder graph
    pi = torch.full((*z.shape[:2], 3), 1 / 3)
    p = sampler.parts
    zg = z.clone().requires_grad_(True)
    motion = p.decode(zg, p.entity_mask)
    energy = p.raw_energy(motion, torch.full((z.shape[0],), T), pi)
    keys = [k for k in MOTION_KEYS if k in motion]
    grads = dict(zip(keys, torch.autograd.grad(energy.sum(), [motion[k] for k in keys], retain_graph=True)))
    with torch.no_grad():
        alignment = (exact_jacobian_transpose(zg, motion, grads) * p.jacobian_transpose(zg, motion, grads)).flatten(1).sum(1)
    assert bool((alignment > 0).any()), "B_rho of the fixture is no descent direction on any val clip"
    plain = _heun_step(sampler, z, pi, T, DELTA, eta_raw=0.0, eta_lat=0.0)
    guided = _heun_step(sampler, z, pi, T, DELTA, eta_raw=ETA_RAW, eta_lat=0.0)
    e_plain, e_guided = _raw(sampler, plain, T, pi), _raw(sampler, guided, T, pi)
    descending = alignment > 0
    assert bool((e_guided[descending] < e_plain[descending]).all()), (alignment, e_guided, e_plain)


def test_the_students_estimate_distances_are_its_distances_from_the_shared_decode(runs):
    """SamplerParts' contract: estimate_distances(D(clamped ẑ_0)) = distances(z, v, t), which decodes
    the same estimate (positions only) itself; v is scaled so that the ±5 clamp bites."""
    sampler, z = _sampler(runs, "guidance.raw_energy_at=estimate")
    p = sampler.parts
    v = 8.0 * torch.randn(z.shape, generator=torch.Generator().manual_seed(1)) * p.entity_mask[:, None, :, None]
    t = torch.full((z.shape[0],), 0.9)
    estimate = z - 0.9 * v
    assert bool((estimate.abs() > 5).any())
    with torch.no_grad():
        shared = p.estimate_distances(p.decode(estimate.clamp(-5, 5), p.entity_mask))
        torch.testing.assert_close(shared, p.distances(z, v, t))


def test_the_teachers_sampled_latent_decodes_to_its_sample(runs):
    """TeacherGenerator.sample_latent is sample before the decode: same seeds, same motion."""
    gen = load_generator(runs["teacher"])
    refs = {c.clip_id: c for c in load_motion_folder(runs["motion"], "val")}
    boards = [sb for sb in load_storyboard_folder(runs["storyboard"], "val") if sb.clip_id in refs]
    jobs = [(sb, refs[sb.clip_id], 0) for sb in boards]
    z, mask = gen.sample_latent(sample_request(gen, jobs, range(len(boards)), "ddim", 3))
    motion, _ = gen.sample(sample_request(gen, jobs, range(len(boards)), "ddim", 3))
    assert z.shape == (len(boards), *gen.latent_shape) and mask.shape == (len(boards), z.shape[2])
    with torch.no_grad():
        decoded = gen.frozen.decoder.decode(z, mask)
    for key, value in motion.items():
        torch.testing.assert_close(decoded[key].float(), value, rtol=0, atol=0)


def test_the_ctmc_updates_every_stride_steps_and_holds_pi_between(runs):
    sampler, z = _sampler(runs, "guidance.eta_raw=0", "guidance.eta_lat=0")  # the schedule alone
    calls = []
    step = sampler.parts.ctmc_step

    def counted(pi, z, motion, t, delta):
        calls.append(round(float(t[0]) * 9))
        return step(pi, z, motion, t, delta)

    sampler.parts.ctmc_step = counted
    _, pi, trace = sampler.sample(z, 9)
    assert calls == [9, 6, 3]  # q = Q, Q − s, ...: every s = 3 solver steps (S43)
    occ = torch.stack(trace.occupancy)  # (Q, B, T_lat, S): π after each solver step
    assert pi.shape == (*z.shape[:2], 3) and torch.allclose(pi.sum(-1), torch.ones(z.shape[:2]))
    for held in (1, 2, 4, 5, 7, 8):  # steps without an update keep the previous π
        assert torch.equal(occ[held], occ[held - 1])
    assert not torch.equal(occ[0], torch.full_like(occ[0], 1 / 3))  # the first update moved π off uniform


def test_interhuman_clips_take_steps_interhuman_and_sample_without_objects(runs, interhuman_chain):
    """Clips of the InterHuman format (no objects) are integrated with ``sampling.steps_interhuman``
    steps when --steps is not given (S4.4: 60; set to 2 here to stay quick)."""
    out = runs["root"] / "gen-interhuman"
    clip = next(load_motion_folder(interhuman_chain["motion"], "train"))  # 4 sequences: no val split
    assert clip.dataset == "interhuman"
    argv = ["sample", "--checkpoint", str(runs["student"]), "--storyboard", str(interhuman_chain["storyboard"]),
            "--motion", str(interhuman_chain["motion"]), "--out", str(out), "--split", "train",
            "--clip", clip.clip_id, "--set", "steps_interhuman=2"]
    assert main(argv) == 0
    assert {r.steps for r in load_generation_records(out)} == {2} and _info(out)["sample"]["steps"] == 2
    clips = list(load_motion_folder(out))
    assert clips and all(c.num_objects == 0 and np.isfinite(c.positions).all() for c in clips)


def test_the_ctmc_run_decides_s_and_must_match_the_students_sub_fields(runs):
    from sketch2colab.datasets.errors import InputFormatError
    from sketch2colab.models.sampler import GuidanceConfig
    from sketch2colab.pipelines.student_guidance import GuidanceRuns

    gen = load_generator(runs["student"], overrides=["guidance.jacobian=exact"])
    assert gen.runs.num_states == 3 and gen.runs.surrogate is None
    exact = GuidanceConfig(jacobian="exact")
    one_field = GuidanceRuns.load(gen.folder, gen.info, gen.frozen.decoder, exact, 1)  # π then only gates E_cnt
    assert one_field.num_states == 3
    with pytest.raises(InputFormatError, match="2 phase sub-fields but its CTMC run .* S = 3"):
        GuidanceRuns.load(gen.folder, gen.info, gen.frozen.decoder, exact, 2)
    off = GuidanceRuns.load(gen.folder, gen.info, gen.frozen.decoder, dataclasses.replace(exact, ctmc=False), 3)
    assert off.ctmc is None and off.describe(exact)["ctmc_checkpoint"] == ""
