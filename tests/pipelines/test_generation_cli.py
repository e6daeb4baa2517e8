"""Generation end to end on tiny data: `s2c train teacher` -> `s2c sample` -> `s2c info` /
load_motion_folder -> `s2c render --motion`, resume, seeds and bad inputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from factories import TINY_CONFIG
from factories import train_cli as _train
from sketch2colab.datasets.generated_shards import load_generation_records
from sketch2colab.datasets.motion_shards import load_motion_folder
from sketch2colab.datasets.shard_folder import list_shards
from sketch2colab.models.metrics import cross_subset
from sketch2colab.pipelines.cli import main
from sketch2colab.pipelines.training import harness
from sketch2colab.pipelines.training.data import collate_batch
from sketch2colab.pipelines.training.experiment import load_experiment
from sketch2colab.pipelines.training.stage_teacher import TeacherStage

SMALL_VQVAE = ["vqvae.model.width=32", "vqvae.model.latent_dim=16", "vqvae.model.codebook_sizes=[32, 32]",
               "vqvae.train.batch_size=8", "vqvae.train.warmup_steps=2"]
SMALL_ALIGN = ["align.model.width=32", "align.model.embed_dim=32", "align.model.heads=2", "align.train.batch_size=8"]
SMALL_TEACHER = ["teacher.model.widths=[16, 24]", "teacher.model.heads=2", "teacher.model.time_dim=32",
                 "teacher.model.route_dim=32", "teacher.train.batch_size=8", "teacher.train.warmup_steps=2"]


@pytest.fixture(scope="module")
def teacher_run(training_chain, tmp_path_factory):
    root = tmp_path_factory.mktemp("generation")
    data = [f"data.motion_dir={training_chain['motion']}", f"data.storyboard_dir={training_chain['storyboard']}"]
    runs = {name: root / name for name in ("vqvae", "align", "teacher")}
    status = (
        _train("vqvae", data + SMALL_VQVAE + [f"vqvae.train.out_dir={runs['vqvae']}", "vqvae.train.steps=3"]),
        _train("align", data + SMALL_ALIGN + [f"align.train.out_dir={runs['align']}", "align.train.steps=2",
                                              f"align.vqvae_checkpoint={runs['vqvae']}"]),
        _train("teacher", data + SMALL_TEACHER + [f"teacher.train.out_dir={runs['teacher']}", "teacher.train.steps=3",
                                                  f"teacher.vqvae_checkpoint={runs['vqvae']}",
                                                  f"teacher.align_checkpoint={runs['align']}"]))
    return {**runs, "root": root, "status": status, **training_chain}


def _sample(run: dict, out: Path, *extra: str) -> int:
    return main(["sample", "--checkpoint", str(run["teacher"]), "--storyboard", str(run["storyboard"]),
                 "--out", str(out), "--split", "val", "--sampler", "ddim", "--steps", "3", *extra])


def test_teacher_trains_and_its_checkpoint_names_the_frozen_runs(teacher_run):
    assert teacher_run["status"] == (0, 0, 0)
    folder = harness.latest_checkpoint(teacher_run["teacher"])
    info = json.loads((folder / "config.json").read_text())
    assert info["stage"] == "teacher"
    assert Path(info["vqvae_checkpoint"]) == teacher_run["vqvae"].resolve()
    assert len(info["vqvae_fingerprint"]) == 16 and len(info["align_fingerprint"]) == 16
    # only the teacher's own weights: nothing of the frozen VQ-VAE or aligner is duplicated
    assert all(key.startswith("net.") for key in load_file(str(folder / "ema.safetensors")))


def test_sample_writes_generated_motion_that_the_motion_tools_read(teacher_run, capsys):
    out = teacher_run["root"] / "gen"
    assert _sample(teacher_run, out, "--samples-per-clip", "2") == 0
    refs = {c.clip_id: c for c in load_motion_folder(teacher_run["motion"], "val")}
    clips = list(load_motion_folder(out, "val"))
    assert len(clips) == 2 * len(refs) and {c.clip_id.split("#")[0] for c in clips} == set(refs)
    for clip in clips:
        ref = refs[clip.clip_id.split("#")[0]]
        assert clip.positions.shape == ref.positions.shape and clip.object_poses.shape == ref.object_poses.shape
        assert clip.fps == ref.fps and clip.object_names == ref.object_names and np.isfinite(clip.positions).all()
    records = list(load_generation_records(out))
    assert {r.sample_index for r in records} == {0, 1} and {r.sampler for r in records} == {"ddim"}
    assert all(r.steps == 3 and r.seconds > 0 for r in records)
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    assert "kind:     generated" in capsys.readouterr().out


def test_sample_resumes_and_is_seeded(teacher_run, capsys):
    a, b, c = (teacher_run["root"] / name for name in ("seed-a", "seed-b", "seed-c"))
    assert _sample(teacher_run, a) == 0 and _sample(teacher_run, b) == 0 and _sample(teacher_run, c, "--seed", "7") == 0
    for x, y in zip(load_motion_folder(a), load_motion_folder(b)):  # same seed, same motion
        assert x.clip_id == y.clip_id
        np.testing.assert_array_equal(x.positions, y.positions)
        np.testing.assert_array_equal(x.object_poses, y.object_poses)
    bytes_a = [p.read_bytes() for p in list_shards(a)]  # (rows differ only in their wall-time column)
    capsys.readouterr()
    assert _sample(teacher_run, a) == 0  # a re-run resumes: nothing left to do, nothing rewritten
    assert "0 shards written" in capsys.readouterr().out and [p.read_bytes() for p in list_shards(a)] == bytes_a
    pos_a = next(load_motion_folder(a)).positions
    assert not np.allclose(pos_a, next(load_motion_folder(c)).positions)  # another seed, another motion
    assert _sample(teacher_run, a, "--guidance-weight", "1.0") == 2  # other settings into the same folder


def test_a_folder_sampled_before_the_protocol_settings_resumes_as_average(teacher_run, capsys):
    out = teacher_run["root"] / "gen-old-info"
    assert _sample(teacher_run, out) == 0
    info_path = out / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    for key in ("protocol", "protocol_seed"):
        del info["config"]["sample"][key]  # as the code before them wrote it
    info_path.write_text(json.dumps(info))
    capsys.readouterr()
    assert _sample(teacher_run, out) == 0 and "0 shards written" in capsys.readouterr().out
    assert _sample(teacher_run, out, "--protocol", "cross") == 2  # another protocol: another folder


def test_cross_protocol_samples_from_the_subset_trajectories_and_evaluates_under_it(teacher_run, capsys):
    gen, report = teacher_run["root"] / "gen-cross", teacher_run["root"] / "report-cross"
    assert _sample(teacher_run, gen, "--protocol", "cross", "--protocol-seed", "5") == 0
    info = json.loads((gen / "meta" / "info.json").read_text())["config"]["sample"]
    assert (info["protocol"], info["protocol_seed"]) == ("cross", 5)
    base = ["evaluate", "--generated", str(gen), "--reference", str(teacher_run["motion"]), "--storyboard",
            str(teacher_run["storyboard"]), "--out", str(report), "--split", "val"]
    capsys.readouterr()
    assert main(base + ["--protocol", "average"]) == 2  # another protocol than it was sampled under
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "--protocol cross" in err and "\n" not in err
    assert main(base) == 0  # default: the protocol it was sampled under
    metrics = json.loads((report / "metrics.json").read_text())
    assert (metrics["protocol"], metrics["protocol_seed"]) == ("cross", 5)
    for row in metrics["per_clip"]["generated"]:
        subset = tuple(int(j) for j in row["cross_joints"].split())
        assert subset == cross_subset(row["reference_clip_id"], 5) and np.isfinite(row["traj_3d"])
    assert "Cross protocol" in (report / "report.md").read_text()


def test_a_teacher_with_the_text_route_trains_on_the_clip_labels_and_samples(teacher_run):
    run = teacher_run["root"] / "teacher-text"
    data = [f"data.motion_dir={teacher_run['motion']}", f"data.storyboard_dir={teacher_run['storyboard']}"]
    assert _train("teacher", data + SMALL_TEACHER + [f"teacher.train.out_dir={run}", "teacher.train.steps=2",
                                                      "teacher.model.text_route=true",
                                                      f"teacher.vqvae_checkpoint={teacher_run['vqvae']}",
                                                      f"teacher.align_checkpoint={teacher_run['align']}"]) == 0
    state = load_file(str(harness.latest_checkpoint(run) / "model.safetensors"))
    assert any(key.startswith("net.routes.text.") for key in state)
    clip = next(load_motion_folder(teacher_run["motion"], "val"))
    assert clip.action  # CORE4D-format clips carry their action label: the route's text
    out = teacher_run["root"] / "gen-text"
    assert main(["sample", "--checkpoint", str(run), "--storyboard", str(teacher_run["storyboard"]), "--out", str(out),
                 "--split", "val", "--sampler", "ddim", "--steps", "2", "--clip", clip.clip_id]) == 0
    assert np.isfinite(next(load_motion_folder(out)).positions).all()


def test_the_teacher_stage_computes_each_clips_frozen_inputs_once_and_reuses_them_exactly(teacher_run):
    data = [f"data.motion_dir={teacher_run['motion']}", f"data.storyboard_dir={teacher_run['storyboard']}"]
    config = load_experiment(TINY_CONFIG, data + SMALL_TEACHER + [f"teacher.vqvae_checkpoint={teacher_run['vqvae']}",
                                                                  f"teacher.align_checkpoint={teacher_run['align']}"])
    stage = TeacherStage(config.data, config.teacher)
    items = [stage.build_loader("train").dataset[i] for i in range(6)]
    keyframes = [int(item["kf_time"].shape[0]) for item in items]
    assert len(set(keyframes)) > 1  # the batches below pad to different keyframe counts
    calls = []
    compute = stage.inputs_cache.compute
    stage.inputs_cache.compute = lambda batch, device: calls.append(list(batch["clip_id"])) or compute(batch, device)
    torch.manual_seed(0)
    teacher = stage.build_model().eval()
    cpu = torch.device("cpu")
    for rows in ([0, 1, 2], [2, 3, 4, 5], [5, 0, 3], [4, 1]):
        batch = collate_batch([items[i] for i in rows], 2, 1)
        z0, cond = stage._inputs(batch, cpu)
        z0_direct, cond_direct = stage._encode_and_lift(batch, cpu)  # what every step computed before
        assert torch.allclose(z0, z0_direct, atol=1e-5)
        assert cond.keyposes_3d.shape == cond_direct.keyposes_3d.shape  # re-padded to this batch's K
        mask = batch["entity_mask"]
        tau = torch.linspace(0.1, 0.9, len(rows))
        with torch.no_grad():
            eps, eps_direct = (teacher.eps(z0, tau, c, mask) for c in (cond, cond_direct))
        assert torch.allclose(eps, eps_direct, atol=1e-5)
    # each clip computed once, alone, when first seen; the last two batches were all cached
    assert calls == [[items[i]["clip_id"]] for i in range(6)] and len(stage.inputs_cache) == 6
    assert len(stage.inputs_cache.row_bytes()) == 6 and min(stage.inputs_cache.row_bytes()) > z0[0].nbytes
    # a clip's cached values are its batch-of-one values, whichever batch first held it
    z0_alone, cond_alone = stage._encode_and_lift(collate_batch([items[2]], 2, 1), cpu)
    z0, cond = stage._inputs(collate_batch([items[2]], 2, 1), cpu)
    assert torch.equal(z0, z0_alone) and torch.equal(cond.paths_3d, cond_alone.paths_3d)


def test_render_plays_a_generated_clip_next_to_its_reference(teacher_run):
    gen = teacher_run["root"] / "gen-render"
    assert _sample(teacher_run, gen) == 0
    clip_id = next(load_motion_folder(gen)).clip_id
    gif, mp4 = teacher_run["root"] / "clip.gif", teacher_run["root"] / "clip.mp4"
    base = ["render", "--motion", str(gen), "--clip", clip_id.split("#")[0], "--reference", str(teacher_run["motion"]),
            "--storyboard", str(teacher_run["storyboard"]), "--panel-size", "64"]
    assert main(base + ["--out", str(gif)]) == 0 and main(base + ["--out", str(mp4)]) == 0
    from PIL import Image
    frames = Image.open(gif).n_frames
    assert frames == next(load_motion_folder(gen)).num_frames and mp4.stat().st_size > 0
    assert main(base[:-2] + ["--out", str(teacher_run["root"] / "clip.avi")]) == 2


def test_bad_sampling_inputs_give_one_line_errors(teacher_run, capsys):
    root = teacher_run["root"]
    cases = [
        (["--checkpoint", str(teacher_run["vqvae"])], "cannot sample"),
        (["--checkpoint", str(root / "nowhere")], "not a training run"),
        (["--clip", "no-such-clip"], "no-such-clip"),
        (["--sampler", "ddpm", "--steps", "5"], "1000"),
    ]
    for extra, message in cases:
        argv = ["sample", "--checkpoint", str(teacher_run["teacher"]), "--storyboard", str(teacher_run["storyboard"]),
                "--out", str(root / "bad"), "--split", "val", "--sampler", "ddim", "--steps", "3"]
        for flag_value in zip(extra[::2], extra[1::2]):
            i = argv.index(flag_value[0]) if flag_value[0] in argv else None
            if i is None:
                argv += list(flag_value)
            else:
                argv[i + 1] = flag_value[1]
        capsys.readouterr()
        assert main(argv) == 2, extra
        err = capsys.readouterr().err.strip()
        assert err.startswith("error:") and message in err and "\n" not in err, (extra, err)


SMALL_STUDENT = ["student.model.widths=[16, 24]", "student.model.heads=2", "student.model.time_dim=32",
                 "student.model.route_dim=32", "student.train.batch_size=8", "student.train.warmup_steps=2"]


def test_student_distils_from_the_teacher_and_samples_with_guided_heun(teacher_run):
    data = [f"data.motion_dir={teacher_run['motion']}", f"data.storyboard_dir={teacher_run['storyboard']}"]
    run = teacher_run["root"] / "student"
    sets = data + SMALL_STUDENT + [f"student.train.out_dir={run}", "student.train.steps=3",
                                   f"student.vqvae_checkpoint={teacher_run['vqvae']}",
                                   f"student.align_checkpoint={teacher_run['align']}",
                                   f"student.teacher_checkpoint={teacher_run['teacher']}"]
    assert _train("student", sets) == 0
    info = json.loads((harness.latest_checkpoint(run) / "config.json").read_text())
    assert info["stage"] == "student" and Path(info["teacher_checkpoint"]) == teacher_run["teacher"].resolve()
    out = teacher_run["root"] / "gen-student"
    argv = ["sample", "--checkpoint", str(run), "--storyboard", str(teacher_run["storyboard"]), "--out", str(out),
            "--split", "val", "--steps", "3"]
    assert main(argv) == 0
    records = list(load_generation_records(out))
    assert {r.sampler for r in records} == {"heun"} and {r.steps for r in records} == {3}
    assert all(np.isfinite(c.positions).all() for c in load_motion_folder(out))
    # the optional micro-Langevin refinement with the teacher's score (S4.4): seeded, and it moves the sample
    refined = [teacher_run["root"] / f"gen-student-langevin{k}" for k in (0, 1)]
    for folder in refined:
        langevin = [str(folder) if a == str(out) else a for a in argv] + ["--set", "guidance.langevin_steps=3"]
        assert main(langevin) == 0
    plain = {c.clip_id: c.positions for c in load_motion_folder(out)}
    first, second = ({c.clip_id: c.positions for c in load_motion_folder(f)} for f in refined)
    assert first.keys() == plain.keys()
    assert all(np.array_equal(first[k], second[k]) for k in first)
    assert all(np.isfinite(first[k]).all() and not np.allclose(first[k], plain[k]) for k in first)
    assert main(argv[:-2] + ["--sampler", "ddpm"]) == 2  # a student integrates with heun only
    bad = sets[:-1] + [f"student.teacher_checkpoint={teacher_run['vqvae']}", f"student.train.out_dir={run}-bad"]
    assert _train("student", bad) == 2  # a VQ-VAE run is not a teacher
