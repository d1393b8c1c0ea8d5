import csv
import json

import numpy as np
import open3d as o3d
import pytest
import torch

from pinchbot.cli import main as cli_main
from pinchbot.config import ConfigError
from pinchbot.frames import REFERENCE_CLOUD_CENTER_M, REFERENCE_CLOUD_SCALE, STAGE_TOP_Z_M
from pinchbot.models.corpus import builtin_corpus, procedural_shape
from pinchbot.models.encoders import (
    EncoderConfig,
    build_encoder,
    load_encoder_config,
    load_pretrained_encoder,
)
from pinchbot.models.pretrain import PretrainConfig, evaluate_pretrained, pretrain
from pinchbot.models.sources import fixed_eval_set, open_source
from pinchbot.utils.checkpoint import load_weights

FAST = dict(
    batch_size=16, n_points=512, decoder_points=256, decoder_hidden=256, warmup_steps=20, eval_shapes=32
)
TRAIN = "builtin:n=256,clay=0"
HELD_OUT = "builtin:seed=77,n=32,clay=0"


@pytest.fixture(scope="module")
def mesh_dir(tmp_path_factory):
    """A small folder of meshes in all four formats, some in a sub-folder."""
    root = tmp_path_factory.mktemp("meshes")
    (root / "sub").mkdir()
    meshes = {
        "sphere.ply": o3d.geometry.TriangleMesh.create_sphere(0.5),
        "cylinder.obj": o3d.geometry.TriangleMesh.create_cylinder(0.4, 0.8),
        "cone.stl": o3d.geometry.TriangleMesh.create_cone(0.5, 1.0),
        "sub/torus.off": o3d.geometry.TriangleMesh.create_torus(0.5, 0.15),
        "sub/box.obj": o3d.geometry.TriangleMesh.create_box(1.0, 0.6, 0.4),
        "sub/wide_cylinder.ply": o3d.geometry.TriangleMesh.create_cylinder(0.6, 0.3),
    }
    for name, mesh in meshes.items():
        mesh.compute_triangle_normals()
        assert o3d.io.write_triangle_mesh(str(root / name), mesh)
    return root


def _shapenet_folder(root, n_train=6, n_test=3):
    """Point-BERT's layout: ShapeNet-55/{train,test}.txt and shapenet_pc/<taxonomy>-<model>.npy (y up)."""
    (root / "ShapeNet-55").mkdir(parents=True)
    (root / "shapenet_pc").mkdir()
    rng = np.random.default_rng(0)
    names = [f"0{2691156 + i}-model{i:03d}.npy" for i in range(n_train + n_test)]
    for name in names:
        p = procedural_shape(rng, 8192).points  # z up -> y up, like ShapeNet
        np.save(root / "shapenet_pc" / name, np.stack([p[:, 0], p[:, 2], -p[:, 1]], 1).astype(np.float32))
    (root / "ShapeNet-55" / "train.txt").write_text("\n".join(names[:n_train]) + "\n")
    (root / "ShapeNet-55" / "test.txt").write_text("\n".join(names[n_train:]) + "\n")
    return root


@pytest.mark.parametrize("name, steps, sizes", [("pointnet", 200, {}), ("pointbert", 150, dict(depth=1))])
def test_pretraining_lowers_heldout_cd_well_below_the_untrained_encoder(
    tmp_path, mesh_dir, name, steps, sizes
):
    cfg = PretrainConfig(
        encoder=EncoderConfig(name=name, preset="small", **sizes),
        data=TRAIN,
        eval_data=HELD_OUT,
        steps=steps,
        checkpoint_every=100,
        **FAST,
    )
    m = pretrain(cfg, tmp_path, progress=False)
    # held-out shapes of another seed: far below the untrained encoder + decoder
    assert m["cd_mm_after"] < 0.3 * m["cd_mm_before"], m
    # the embedding carries the shape: a shape's own reconstruction beats another shape's
    assert m["cd_mm_after"] < 0.8 * m["cd_mm_shuffled_after"], m
    # and shapes of a mesh folder it never saw
    meshes = evaluate_pretrained(tmp_path, str(mesh_dir))
    assert meshes["eval_shapes"] == 6
    assert meshes["cd_mm_after"] < 0.5 * meshes["cd_mm_before"], meshes
    # the output folder: weights + config, log with CD before and after, metrics as JSON
    assert json.loads((tmp_path / "metrics.json").read_text()) == m
    rows = list(csv.DictReader(open(tmp_path / "log.csv")))
    assert rows[0]["step"] == "0" and float(rows[0]["eval_cd_mm"]) == pytest.approx(
        m["cd_mm_before"], abs=1e-3
    )
    assert float(rows[-1]["eval_cd_mm"]) == pytest.approx(m["cd_mm_after"], abs=1e-3)
    enc = build_encoder(load_encoder_config(tmp_path))
    load_pretrained_encoder(enc, tmp_path, cfg.encoder)


def test_a_shapenet55_folder_and_a_mesh_folder_load_and_train(tmp_path, mesh_dir):
    root = _shapenet_folder(tmp_path / "ShapeNet55-34")
    train, test = open_source(str(root), "train"), open_source(str(root), "test")
    assert (len(train), len(test)) == (6, 3) and "train" in train.describe and "test" in test.describe
    # y-up ShapeNet clouds arrive z-up in the canonical frame: the same shape as before the y-up turn
    rng = np.random.default_rng(0)
    first = procedural_shape(rng, 8192).points
    assert np.allclose(np.sort(train.get(0).points[:, 2]), np.sort(first[:, 2]), atol=1e-5)
    meshes = open_source(str(mesh_dir))
    assert len(meshes) == 6
    for data in (str(root), str(mesh_dir)):
        out = tmp_path / ("out-" + str(abs(hash(data))))
        cfg = PretrainConfig(
            encoder=EncoderConfig(name="pointbert", preset="small", depth=1),
            data=data,
            steps=5,
            **{**FAST, "warmup_steps": 2, "eval_shapes": 4},
        )
        m = pretrain(cfg, out, progress=False)
        assert m["finished"] and np.isfinite(m["cd_mm_after"])
    assert (
        "ShapeNet55 test"
        in pretrain(
            PretrainConfig(encoder=EncoderConfig(preset="small"), data=str(root), steps=2, **FAST),
            tmp_path / "sn",
            progress=False,
        )["eval_data"]
    )


def test_a_corrupt_or_misshaped_file_gets_a_clear_error_naming_it(tmp_path, mesh_dir):
    root = _shapenet_folder(tmp_path / "sn")
    bad = root / "shapenet_pc" / "02691157-model001.npy"
    np.save(bad, np.zeros((8192, 2), np.float32))
    with pytest.raises(ValueError, match="model001.npy.*shape"):
        open_source(str(root))
    bad.write_bytes(b"this is not numpy")
    with pytest.raises(ValueError, match="model001.npy.*not a readable"):
        open_source(str(root))
    bad.unlink()
    with pytest.raises(FileNotFoundError, match="model001.npy.*missing"):
        open_source(str(root))
    np.save(bad, np.full((8192, 3), np.nan, np.float32))
    with pytest.raises(ValueError, match="model001.npy.*NaN"):
        open_source(str(root)).get(1)
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    (meshes / "good.obj").write_text((mesh_dir / "cylinder.obj").read_text())
    (meshes / "broken.stl").write_bytes(b"\x00garbage" * 10)
    with pytest.raises(ValueError, match="broken.stl"):
        open_source(str(meshes))
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="neither"):
        open_source(str(tmp_path / "empty"))
    with pytest.raises(ValueError, match="unknown option"):
        open_source("builtin:colour=red")


def test_an_interrupted_run_resumes_to_the_same_weights_and_a_finished_run_is_not_retrained(tmp_path):
    cfg = PretrainConfig(
        encoder=EncoderConfig(preset="small"),
        data="builtin:n=64,clay=0",
        eval_data=HELD_OUT,
        steps=30,
        checkpoint_every=10,
        **FAST,
    )
    full = pretrain(cfg, tmp_path / "full", progress=False)
    assert pretrain(cfg, tmp_path / "cut", progress=False, stop_at=20) == {"finished": False, "step": 20}
    resumed = pretrain(cfg, tmp_path / "cut", progress=False)
    a, _ = load_weights(tmp_path / "full" / "encoder.safetensors")
    b, _ = load_weights(tmp_path / "cut" / "encoder.safetensors")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert resumed["cd_mm_before"] == full["cd_mm_before"]
    assert resumed["cd_mm_after"] == pytest.approx(full["cd_mm_after"], rel=1e-6)
    steps = [int(r["step"]) for r in csv.DictReader(open(tmp_path / "cut" / "log.csv"))]
    assert steps == [int(r["step"]) for r in csv.DictReader(open(tmp_path / "full" / "log.csv"))]
    mtime = (tmp_path / "full" / "checkpoint" / "state.safetensors").stat().st_mtime_ns
    assert pretrain(cfg, tmp_path / "full", progress=False) == full
    assert (tmp_path / "full" / "checkpoint" / "state.safetensors").stat().st_mtime_ns == mtime
    with pytest.raises(ValueError, match="lr: 0.001 -> 0.01"):
        pretrain(PretrainConfig(**{**cfg.__dict__, "lr": 0.01}), tmp_path / "full", progress=False)


def test_cli_pretrain_writes_a_loadable_encoder(tmp_path, capsys):
    out = tmp_path / "run"
    rc = cli_main(
        [
            "pretrain",
            "--encoder",
            "pointbert",
            "--preset",
            "small",
            "--data",
            "builtin:n=32,clay=0",
            "--out",
            str(out),
            "--steps",
            "3",
            "--quiet",
            "n_points=256",
            "batch_size=4",
            "eval_shapes=4",
            "encoder.depth=1",
            "decoder_points=128",
            "decoder_hidden=128",
        ]
    )
    assert rc == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["encoder"] == "pointbert" and printed["steps"] == 3
    cfg = load_encoder_config(out)
    assert (cfg.name, cfg.preset, cfg.depth) == ("pointbert", "small", 1)
    load_pretrained_encoder(build_encoder(cfg), out, cfg)
    assert cli_main(["pretrain", "--out", str(tmp_path / "x"), "steps=-1"]) == 2


def test_builtin_corpus_is_seeded_and_holds_simulator_clay_states(tmp_path, monkeypatch):
    monkeypatch.setenv("PINCHBOT_CACHE_DIR", str(tmp_path))
    a, b = builtin_corpus(8, seed=0, clay_fraction=0.5), builtin_corpus(8, seed=0, clay_fraction=0.5)
    assert all(np.array_equal(x.points, y.points) for x, y in zip(a, b))
    other = builtin_corpus(8, seed=1, clay_fraction=0.0)
    assert not np.array_equal(a[-1].points, other[-1].points)
    clay = [s for s in a if s.size_m is not None]
    assert len(clay) == 4 and all(0.04 < s.size_m < 0.16 for s in clay)


def test_shapes_are_placed_on_the_stage_at_bowl_scale_in_the_policys_normalisation():
    clouds = fixed_eval_set(open_source("builtin:n=64,clay=0"), 64, 1024, seed=0)
    metres = clouds / REFERENCE_CLOUD_SCALE + np.asarray(REFERENCE_CLOUD_CENTER_M)
    extent = (metres.max(1) - metres.min(1)).max(1)
    # sizes 5-13 cm = bounding-cylinder diameter or height, so the box extent is >= 5 cm / sqrt(2)
    assert extent.min() > 0.035 and extent.max() < 0.1305
    assert np.allclose(metres[:, :, 2].min(1), STAGE_TOP_Z_M, atol=2e-3)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(steps=0), "pretrain.steps"),
        (dict(loss="l2"), "pretrain.loss"),
        (dict(n_points=16, encoder=EncoderConfig(name="pointbert")), "pretrain.n_points"),
    ],
)
def test_bad_pretrain_config_values_are_rejected_naming_the_field(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        PretrainConfig(**kwargs)


def test_pretraining_writes_train_and_heldout_cd_to_tensorboard_once_per_step_across_a_resume(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg = PretrainConfig(
        encoder=EncoderConfig(preset="small"),
        data="builtin:n=64,clay=0",
        eval_data="builtin:seed=77,n=8,clay=0",
        steps=6,
        eval_every=3,
        checkpoint_every=2,
        log_every=1,
        **{**FAST, "batch_size": 4, "n_points": 256, "warmup_steps": 2, "eval_shapes": 8},
    )
    pretrain(cfg, tmp_path, progress=False, stop_at=3)  # interrupted at step 3, then resumed
    m = pretrain(cfg, tmp_path, progress=False)
    events = EventAccumulator(str(tmp_path / "tb"))
    events.Reload()
    assert {"train/cd_mm", "train/lr", "heldout/cd_mm"} <= set(events.Tags()["scalars"])
    rows = list(csv.DictReader(open(tmp_path / "log.csv")))
    train = [(int(r["step"]), float(r["train_cd_mm"])) for r in rows if r["train_cd_mm"]]
    logged = [(e.step, e.value) for e in events.Scalars("train/cd_mm")]
    assert [s for s, _ in logged] == [1, 2, 3, 4, 5, 6] == [s for s, _ in train]
    assert np.allclose([v for _, v in logged], [v for _, v in train], rtol=1e-6)
    heldout = [(e.step, e.value) for e in events.Scalars("heldout/cd_mm")]
    assert [s for s, _ in heldout] == [0, 3, 6]
    assert heldout[0][1] == pytest.approx(m["cd_mm_before"], abs=1e-3)
    assert heldout[-1][1] == pytest.approx(m["cd_mm_after"], abs=1e-3)
