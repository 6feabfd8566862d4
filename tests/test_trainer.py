"""The trainer: settings, batches, a SIGKILL-safe resume, DDP equivalence, and overfitting one scene."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from annotate.cli import main as cli
from annotate.trainer.batches import BatchMaker, SampleConfig, frame_size
from annotate.trainer.optim import OptimConfig, lr_factor
from annotate.trainer.settings import load_train_config, parse_root
from stages.base import ConfigError

SMALL = [
    "--set", "sample.pixel_area=1536", "--set", "sample.frames=[2,3]", "--set", "loss.matching.queries=4",
    "--set", "log_every=1",
]  # fmt: skip


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth")
    assert cli(["synth", str(root), "--preset", "static-orbit", "--frames", "6", "--size", "96x64"]) == 0
    return root


def _annotate(*args: str) -> list[str]:
    return [sys.executable, "-m", "annotate.cli", *args]


def test_settings_from_toml_and_overrides(tmp_path):
    toml = tmp_path / "train.toml"
    toml.write_text('steps = 50\npreset = "tiny"\n[optim]\nlr = 1e-3\n[loss.matching]\nqueries = 8\n')
    cfg = load_train_config(toml, ["optim.warmup=0.1", "sample.frames=[2, 4]", "loss.camera=2"])
    assert (cfg.steps, cfg.optim.lr, cfg.optim.warmup, cfg.loss.matching.queries) == (50, 1e-3, 0.1, 8)
    assert cfg.sample.frames == (2, 4) and cfg.loss.camera == 2.0
    with pytest.raises(ConfigError, match="unknown keys"):
        load_train_config(None, ["optim.learning_rate=1"])
    with pytest.raises(ConfigError, match="expected an integer"):
        load_train_config(None, ["steps=many"])
    assert parse_root("data/real:0.2") == ("data/real", 0.2)
    assert parse_root("data/synth") == ("data/synth", 1.0)


def test_schedule_warms_up_then_decays_to_the_floor():
    cfg = OptimConfig()
    factors = [lr_factor(s, 200, cfg) for s in range(200)]
    assert factors[0] == pytest.approx(0.1) and factors[9] == pytest.approx(1.0)  # 5 % of 200 = 10 steps
    assert all(a >= b for a, b in itertools.pairwise(factors[9:]))
    assert factors[-1] == pytest.approx(cfg.final_lr_ratio, abs=1e-3)


def test_batches_follow_the_sample_settings_and_the_step_alone(synth_root):
    cfg = SampleConfig(frames=(2, 4), pixel_area=64 * 96)
    maker = BatchMaker([(synth_root, 1.0)], cfg, seed=3)
    a, b = maker.batch(5, [0, 1]), BatchMaker([(synth_root, 1.0)], cfg, seed=3).batch(5, [0, 1])
    assert all(torch.equal(a[k], b[k]) for k in a)
    frames, (h, w) = maker.step_shape(5)
    assert a["images"].shape == (2, frames, 3, h, w) and h % 16 == 0 and w % 16 == 0
    assert 0.33 - 0.1 <= h / w <= 1.33 + 0.1
    assert abs(h * w - 64 * 96) / (64 * 96) < 0.5
    assert frame_size(512 * 512, 1.0, 16) == (512, 512)
    # The principal point of a centred crop stays at the image centre (pixel centres at +0.5).
    plain = BatchMaker([(synth_root, 1.0)], SampleConfig(frames=(2, 2), pixel_area=48 * 96, aspect=(0.5, 0.5),
                                                          augment=False))  # fmt: skip
    k = plain.batch(0, [0])["intrinsics"][0, 0]
    assert abs(k[0, 2].item() - 48.0) < 1e-4 and abs(k[1, 2].item() - 24.0) < 1e-4
    assert bool((a["depth"][~a["valid"]] == 0).all())


def test_crops_keep_the_principal_point_at_the_image_centre(synth_root):
    def batches(**kw):
        maker = BatchMaker([(synth_root, 1.0)], SampleConfig(frames=(3, 3), pixel_area=48 * 96, **kw), seed=1)
        return [maker.batch(step, [0]) for step in range(6)]

    def pp_offsets(bs):  # pixels from the image centre, per step
        return [float((b["intrinsics"][0, :, :2, 2] - torch.tensor(b["images"].shape[-1:-3:-1]) / 2).abs().max())
                for b in bs]  # fmt: skip

    plain = batches()
    assert max(pp_offsets(plain)) <= 1.0  # centred on the principal point, to the crop's whole-pixel offset
    assert max(pp_offsets(batches(random_crop=True))) > 4.0  # random placement moves it


def test_a_killed_run_resumes_to_the_same_parameters(synth_root, tmp_path):
    args = ["train", "--data", str(synth_root), *SMALL, "--set", "steps=6", "--set", "checkpoint_every=2"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    straight = tmp_path / "straight"
    subprocess.run(_annotate(*args, "--out", str(straight)), check=True, env=env, capture_output=True)
    killed = tmp_path / "killed"
    proc = subprocess.Popen(_annotate(*args, "--out", str(killed)), env=env, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not (killed / "checkpoints" / "step-0000002" / "state.pt").exists():
        assert proc.poll() is None and time.monotonic() < deadline, "the run ended before its first checkpoint"
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (killed / "checkpoints" / "step-0000006").exists()
    subprocess.run(_annotate(*args, "--out", str(killed), "--resume"), check=True, env=env, capture_output=True)
    a = load_file(str(straight / "checkpoints" / "step-0000006" / "model.safetensors"))
    b = load_file(str(killed / "checkpoints" / "step-0000006" / "model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    steps = [json.loads(line)["step"] for line in (killed / "metrics.jsonl").read_text().splitlines()]
    assert steps[-1] == 6


@pytest.mark.slow
@pytest.mark.parametrize("strategy", ["ddp", "fsdp"])
def test_two_processes_match_one_process_with_the_same_global_batch(synth_root, tmp_path, strategy):
    common = ["train", "--data", str(synth_root), *SMALL, "--set", "steps=20", "--set", "checkpoint_every=20"]
    common += ["--set", f"strategy={strategy}"]
    common += ["--set", "sample.augment=false"]
    # gloo otherwise picks the interface of the host name; the two processes talk over loopback only
    env = {**os.environ, "OMP_NUM_THREADS": "1", "GLOO_SOCKET_IFNAME": "lo", "MASTER_ADDR": "127.0.0.1"}
    single = tmp_path / "single"
    subprocess.run(_annotate(*common, "--set", "batch_size=2", "--out", str(single)), check=True, env=env,
                   capture_output=True)  # fmt: skip
    ddp = tmp_path / "ddp"
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--local-addr", "127.0.0.1"]
    torchrun += ["--nproc_per_node", "2"]
    subprocess.run([*torchrun, "-m", "annotate.cli", *common, "--set", "batch_size=1", "--out", str(ddp)],
                   check=True, env=env, capture_output=True)  # fmt: skip
    a = load_file(str(single / "checkpoints" / "step-0000020" / "model.safetensors"))
    b = load_file(str(ddp / "checkpoints" / "step-0000020" / "model.safetensors"))
    worst = max((a[k] - b[k]).abs().max().item() for k in a)
    assert worst <= 1e-5, worst


@pytest.mark.slow
def test_tiny_overfits_one_scene_and_scores_through_predict_and_eval(synth_root, tmp_path):
    run, pred = tmp_path / "run", tmp_path / "pred"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    args = ["train", "--data", str(synth_root), "--out", str(run), "--set", "steps=600", "--set", "log_every=50"]
    args += ["--set", "sample.frames=[6,6]", "--set", "sample.pixel_area=6144", "--set", "sample.augment=false"]
    args += ["--set", "sample.random_anchor=false", "--set", "optim.lr=2e-3", "--set", "checkpoint_every=600"]
    args += ["--set", "prior_init=false"]  # from an arbitrary camera output: the fall measures fitting alone
    subprocess.run(_annotate(*args), check=True, env=env, capture_output=True)
    metrics = {m["step"]: m for m in map(json.loads, (run / "metrics.jsonl").read_text().splitlines())}
    assert metrics[300]["loss"] <= metrics[1]["loss"] / 10, (metrics[1]["loss"], metrics[300]["loss"])
    assert metrics[600]["camera"] <= metrics[1]["camera"] / 10
    frames = synth_root / "frames" / "static-orbit"
    subprocess.run(_annotate("predict", str(run), str(frames), "--out", str(pred), "--pixel-area", "6144"),
                   check=True, env=env, capture_output=True)  # fmt: skip
    out = subprocess.run(_annotate("eval", "--pred", str(pred), "--gt", str(synth_root / "gt"), "--json"),
                         check=True, capture_output=True, text=True).stdout  # fmt: skip
    scores = json.loads(out.splitlines()[0])
    assert scores["auc30"] >= 90 and scores["delta125"] >= 90, scores


def test_the_cuda_step_script_runs_its_cpu_path_and_refuses_without_cuda():
    script = Path(__file__).parent.parent / "benchmarks" / "cuda_train_step.py"
    args = [sys.executable, str(script), "--preset", "tiny", "--frames", "2", "--size", "32", "--steps", "1"]
    out = subprocess.run([*args, "--device", "cpu"], check=True, capture_output=True, text=True).stdout
    rows = [line for line in out.splitlines() if line.startswith("| VGGT")]
    assert [r.split("|")[1].strip() for r in rows] == ["VGGT-Ω", "VGGT-style"]
    assert all(float(r.split("|")[2]) > 0 for r in rows)
    if not torch.cuda.is_available():
        assert subprocess.run(args, capture_output=True).returncode == 2


def test_a_run_folder_with_checkpoints_needs_resume(synth_root, tmp_path):
    args = ["train", "--data", str(synth_root), "--out", str(tmp_path / "run"), *SMALL, "--set", "steps=1"]
    assert cli(args) == 0
    assert cli(args) == 2  # a second run into the same folder would mix two runs' checkpoints
    assert cli([*args, "--resume"]) == 0
    with pytest.raises(SystemExit):
        cli(["train", "--out", str(tmp_path / "x")])  # --data is required
    assert cli(["train", "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "y")]) == 2


def test_a_random_model_starts_at_the_datas_camera_prior(synth_root):
    from annotate.trainer.batches import BatchMaker, SampleConfig
    from annotate.trainer.model.pose_encoding import encode
    from annotate.trainer.model.vggt_omega import VGGTOmega, preset
    from annotate.trainer.train import set_camera_prior
    from stages.common.layout import read_scene

    torch.manual_seed(0)
    model = VGGTOmega(preset("tiny")).eval()
    maker = BatchMaker([(synth_root, 1.0)], SampleConfig(pixel_area=6144, frames=(3, 3)))
    fov = set_camera_prior(model, maker, samples=4)
    gt = read_scene(synth_root / "gt" / "static-orbit", load_depths=False)
    h, w = gt.images[0].shape[:2]
    want = encode(torch.as_tensor(gt.cam_from_worlds[:1]), torch.as_tensor(gt.intrinsics[:1]), (h, w))[0, 7:]
    torch.testing.assert_close(fov, want.float(), atol=1e-5, rtol=0)  # one scene: its own FoV
    with torch.no_grad():
        pose = model(maker.batch(0, [0])["images"])["pose_enc"][0]
    torch.testing.assert_close(pose[:, 7:], fov.expand(3, 2), atol=1e-6, rtol=0)  # FoV exactly the prior
    q = pose[:, 3:7] / pose[:, 3:7].norm(dim=-1, keepdim=True)
    angle = torch.rad2deg(2 * torch.acos(q[:, 3].abs().clamp(max=1.0)))
    assert angle.max() < 10.0  # near identity: shrunk random weights around the identity bias
