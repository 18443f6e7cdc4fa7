"""``catpose eval`` and ``catpose estimate`` end to end on a tiny dataset and model."""

import importlib.metadata
import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from PIL import Image

from catpose.cli import main
from catpose.eval.nocs_metrics import SUMMARY_METRICS

SMOKE = Path(__file__).resolve().parents[2] / "training" / "smoke.yaml"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("evalcli")
    spec = root / "spec.yaml"
    spec.write_text(yaml.safe_dump({"views": 2, "intrinsics": "150.0,148.0,63.3,47.6,128,96",
                                    "sensor": "clean", "distance": [0.6, 0.8], "categories": ["mug", "can"]}))  # fmt: skip
    data, run = root / "d", root / "run"
    assert (
        main(["synth", "--spec", str(spec), "--out", str(data), "--num-scenes", "3", "--quiet"])
        == 0
    )
    assert main(["coarse-pc", "--data", str(data), "--views", "4", "--quiet"]) == 0
    common = ["--config", str(SMOKE), "--data", str(data), "--out", str(run), "--quiet",
              "--set", "deform.optim.epochs=1", "--set", "register.optim.epochs=1"]  # fmt: skip
    assert main(["train", "deform", *common]) == 0
    assert main(["train", "register", *common, "--deform", str(run / "deform" / "last.ckpt")]) == 0
    return data, run


def test_eval_writes_the_report_with_the_schema(trained, tmp_path, capsys):
    data, run = trained
    out = tmp_path / "report"
    assert (
        main(
            [
                "eval",
                "--data",
                str(data),
                "--model",
                str(run),
                "--out",
                str(out),
                "--methods",
                "ours,ours+icp,icp",
                "--quiet",
            ]
        )
        == 0
    )
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["iou_mode"] == "correct"
    assert set(metrics["methods"]) == {"ours", "ours+icp", "icp"}
    for result in metrics["methods"].values():
        assert set(SUMMARY_METRICS) | {"CD"} <= set(result["mean"])
        for values in result["per_category"].values():
            assert set(SUMMARY_METRICS) | {"CD"} <= set(values)
            assert all(v is None or 0 <= v <= 100 for k, v in values.items() if k != "CD")
    report = (out / "report.md").read_text()
    assert "| method | IoU25 |" in report and "template CD" in report
    # the machine the numbers came from, by its own sources (os, torch, package metadata)
    machine = metrics["machine"]
    assert machine["logical_cpus"] == os.cpu_count() and machine["torch"] == torch.__version__
    assert machine["mitsuba"] == importlib.metadata.version("mitsuba")
    assert f"Machine: {machine['cpu']}, {os.cpu_count()} logical CPUs" in report
    assert Image.open(out / "mAP.png").size[0] > 500
    assert list((out / "overlays").glob("*.png"))
    assert "ours+icp" in capsys.readouterr().out


def test_eval_icp_needs_no_model_and_learned_methods_do(trained, tmp_path, capsys):
    data, _ = trained
    assert (
        main(
            [
                "eval",
                "--data",
                str(data),
                "--out",
                str(tmp_path / "r"),
                "--methods",
                "icp",
                "--quiet",
                "--max-items",
                "3",
            ]
        )
        == 0
    )
    assert json.loads((tmp_path / "r" / "metrics.json").read_text())["instances"] == 3
    assert (
        main(["eval", "--data", str(data), "--out", str(tmp_path / "r2"), "--methods", "ours"]) == 2
    )
    assert "need --model" in capsys.readouterr().err


def test_estimate_writes_every_instance_and_rejects_a_wrong_camera(trained, tmp_path, capsys):
    data, run = trained
    out = tmp_path / "result.json"
    code = main(["estimate", "--depth", str(data / "0000_depth.png"), "--mask", str(data / "0000_mask.png"),
                 "--intrinsics", "150.0,148.0,63.3,47.6", "--category", "mug", "--model", str(run),
                 "--out", str(out), "--viz", str(tmp_path / "viz.png")])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    result = json.loads(out.read_text())
    mask = np.asarray(Image.open(data / "0000_mask.png"))
    assert {r["instance_id"] for r in result["instances"]} == set(np.unique(mask).tolist()) - {255}
    for r in result["instances"]:
        assert np.allclose(np.asarray(r["sRT"])[3], [0, 0, 0, 1]) and r["scale"] > 0
    assert (tmp_path / "viz.png").is_file()
    code = main(["estimate", "--depth", str(data / "0000_depth.png"), "--mask", str(data / "0000_mask.png"),
                 "--intrinsics", "nocs-real", "--category", "mug", "--model", str(run), "--out", str(out)])  # fmt: skip
    err = capsys.readouterr().err
    assert (
        code == 2 and "intrinsics describe a 480x640" in err and len(err.strip().splitlines()) == 1
    )


def test_estimate_takes_the_camera_from_a_json_file(trained, tmp_path, capsys):
    data, run = trained
    common = ["estimate", "--depth", str(data / "0000_depth.png"), "--mask", str(data / "0000_mask.png"),
              "--category", "mug", "--model", str(run), "--refine", "icp"]  # fmt: skip
    camera = json.loads((data / "0000_gt.json").read_text())["intrinsics"]
    typed = ",".join(str(camera[k]) for k in ("fx", "fy", "cx", "cy", "width", "height"))
    runs = {
        "typed": typed,  # the oracle: the frame's numbers, typed in
        "gt": str(data / "0000_gt.json"),  # the synthetic frame's own ground truth file
        "result": str(tmp_path / "typed.json"),  # catpose estimate's result of the first run
    }
    results = {}
    for name, intrinsics in runs.items():
        out = tmp_path / f"{name}.json"
        code = main([*common, "--intrinsics", intrinsics, "--out", str(out)])
        assert code == 0, capsys.readouterr().err
        results[name] = json.loads(out.read_text())
    assert results["typed"]["intrinsics"] == camera
    for name in ("gt", "result"):
        assert results[name]["intrinsics"] == camera
        for got, want in zip(
            results[name]["instances"], results["typed"]["instances"], strict=True
        ):
            np.testing.assert_allclose(got["sRT"], want["sRT"], atol=1e-9)
    code = main(
        [*common, "--intrinsics", str(tmp_path / "none.json"), "--out", str(tmp_path / "x.json")]
    )
    err = capsys.readouterr().err
    assert code == 2 and "none.json: no such file" in err and len(err.strip().splitlines()) == 1


def test_instance_protocol_uses_the_instances_own_mesh(trained, tmp_path):
    data, _ = trained
    exact, perturbed = tmp_path / "exact", tmp_path / "perturbed"
    common = [
        "eval",
        "--data",
        str(data),
        "--methods",
        "icp",
        "--protocol",
        "instance",
        "--quiet",
        "--max-items",
        "4",
    ]
    assert main([*common, "--out", str(exact), "--cage-strength", "0"]) == 0
    assert main([*common, "--out", str(perturbed), "--cage-strength", "0.2"]) == 0
    m0 = json.loads((exact / "metrics.json").read_text())
    m1 = json.loads((perturbed / "metrics.json").read_text())
    assert m0["protocol"] == "instance"
    cd0 = list(m0["methods"]["icp"]["template_CD"].values())
    cd1 = list(m1["methods"]["icp"]["template_CD"].values())
    assert max(cd0) < 1.0  # the unperturbed instance itself: sampling noise only (x1e-3)
    assert min(cd1) > max(cd0)  # the box cage moves the surface
    assert 0 <= m0["methods"]["icp"]["mean"]["ADD_AUC"] <= 100


def test_ablations_evaluate_no_deformation_and_sibling_runs(trained, tmp_path):
    data, run = trained
    ablation = run / "ablations" / "no-render"
    assert main(["train", "register", "--config", str(SMOKE), "--data", str(data), "--out", str(ablation),
                 "--deform", str(run / "deform" / "last.ckpt"), "--renderer", "none", "--quiet",
                 "--set", "register.optim.epochs=1"]) == 0  # fmt: skip
    direct = run / "ablations" / "no-register"
    assert main(["train", "register", "--config", str(SMOKE), "--data", str(data), "--out", str(direct),
                 "--deform", str(run / "deform" / "last.ckpt"), "--quiet", "--set", "register.optim.epochs=1",
                 "--set", "register.model_kind=direct"]) == 0  # fmt: skip
    points = run / "ablations" / "points"  # Ours-P: both stages with the point template
    assert main(["train", "deform", "--config", str(SMOKE), "--data", str(data), "--out", str(points),
                 "--quiet", "--set", "deform.optim.epochs=1", "--set", "deform.template=points"]) == 0  # fmt: skip
    assert main(["train", "register", "--config", str(SMOKE), "--data", str(data), "--out", str(points),
                 "--deform", str(points / "deform" / "last.ckpt"), "--quiet",
                 "--set", "register.optim.epochs=1"]) == 0  # fmt: skip
    out = tmp_path / "abl"
    # without the table (--no-support): on it, Ours's mesh is stretched to stand on it
    assert main(["eval", "--data", str(data), "--model", str(run), "--out", str(out), "--methods", "ours",
                 "--ablations", "--quiet", "--max-items", "4", "--no-support"]) == 0  # fmt: skip
    metrics = json.loads((out / "metrics.json").read_text())
    assert {"ours", "ours-nodef", "ours[no-render]", "ours[no-register]"} <= set(metrics["methods"])
    assert metrics["methods"]["ours[no-register]"]["failures"] == 0
    assert metrics["methods"]["ours[points]"]["failures"] == 0
    assert metrics["methods"]["ours[points]"]["mean"]["CD"] > 0
    for name in ("no-render", "no-register", "points"):  # each sibling refined by rc too
        assert metrics["methods"][f"ours+rc[{name}]"]["failures"] == 0
    nodef = metrics["methods"]["ours-nodef"]
    # without deformation the shape is the template itself
    assert nodef["mean"]["CD"] == pytest.approx(
        sum(nodef["template_CD"].values()) / len(nodef["template_CD"]), rel=1e-6
    )
    report = (out / "report.md").read_text()
    assert "## Ablations" in report and "w/o rendering" in report and "w/o deformation" in report
    assert "w/o registration" in report and "Ours-P" in report


def test_export_nocs_writes_the_reference_layout_per_method_and_frame(trained, tmp_path):
    """Every frame of every method as a pickle of plain numpy arrays; the ground truth in
    it is the frame's gt.json and mask (read here independently), scale in the RTs."""
    import pickle

    data, run = trained
    export = tmp_path / "nocs"
    assert main(["eval", "--data", str(data), "--model", str(run), "--out", str(tmp_path / "r"),
                 "--methods", "ours,icp", "--export-nocs", str(export), "--quiet"]) == 0  # fmt: skip
    from catpose.io.nocs import read_frame_depth

    def estimated(frame):  # the instances evaluation keeps: >= 32 masked pixels with depth
        mask = np.asarray(Image.open(data / f"{frame}_mask.png"))
        depth = read_frame_depth(data, frame)
        instances = json.loads((data / f"{frame}_gt.json").read_text())["instances"]
        return [t for t in instances if ((mask == t["instance_id"]) & (depth > 0)).sum() >= 32]

    frames = sorted(p.name.replace("_gt.json", "") for p in data.glob("*_gt.json"))
    frames = [f for f in frames if estimated(f)]  # a frame with nothing to estimate: no file
    assert sorted(p.name for p in export.iterdir()) == ["icp", "ours"]
    nocs_ids = {"bottle": 1, "bowl": 2, "camera": 3, "can": 4, "laptop": 5, "mug": 6}
    for method in ("icp", "ours"):
        assert sorted(p.name for p in (export / method).iterdir()) == [
            f"results_{f}.pkl" for f in frames
        ]
        for frame in frames:
            with open(export / method / f"results_{frame}.pkl", "rb") as handle:
                r = pickle.load(handle)
            assert all(isinstance(v, np.ndarray) for v in r.values())
            truth = estimated(frame)
            mask = np.asarray(Image.open(data / f"{frame}_mask.png"))
            n = len(truth)
            shapes = {"gt_class_ids": (n,), "gt_bboxes": (n, 4), "gt_RTs": (n, 4, 4),
                      "gt_scales": (n, 3), "gt_handle_visibility": (n,)}  # fmt: skip
            m = len(r["pred_class_ids"])
            shapes.update({"pred_class_ids": (m,), "pred_bboxes": (m, 4), "pred_scores": (m,),
                           "pred_RTs": (m, 4, 4), "pred_scales": (m, 3)})  # fmt: skip
            assert {k: v.shape for k, v in r.items()} == shapes
            assert m == n  # one estimate per instance (none failed on this data)
            for k, t in enumerate(truth):
                assert r["gt_class_ids"][k] == nocs_ids[t["category"]]
                np.testing.assert_allclose(r["gt_RTs"][k], t["sRT"], atol=1e-6)
                np.testing.assert_allclose(
                    r["gt_scales"][k], np.array(t["size"]) / t["scale"], rtol=1e-5
                )
                rows, cols = np.nonzero(mask == t["instance_id"])
                box = [rows.min(), cols.min(), rows.max() + 1, cols.max() + 1]
                assert r["gt_bboxes"][k].tolist() == box
                assert r["pred_bboxes"][k].tolist() == box
            assert (r["pred_RTs"][:, 3] == [0, 0, 0, 1]).all()
            assert np.all((r["pred_scores"] >= 0) & (r["pred_scores"] <= 1))


def test_learned_methods_pay_for_the_frames_plane_fit(trained, monkeypatch):
    """s/object of a learned method with the table includes each frame's plane fit, charged
    to the frame's first instance: with each fit reported as taking 100 s, exactly the
    first instance of each frame takes longer than that; none of the ICP baseline's does
    (it never uses the plane)."""
    from catpose.data import ObjectCropDataset
    from catpose.eval.evaluate import evaluate

    data, run = trained
    load = ObjectCropDataset.__getitem__

    def with_slow_fits(self, index):
        item = load(self, index)
        if item.get("up_seconds", 0.0) > 0.0:  # this item fitted its frame's plane
            item["up_seconds"] = 100.0
        return item

    monkeypatch.setattr(ObjectCropDataset, "__getitem__", with_slow_fits)
    evaluation = evaluate(data, model=run, methods=("ours", "icp"), progress=False)
    frames = [truth.image for truth in evaluation.truths]
    firsts = np.asarray([frame not in frames[:i] for i, frame in enumerate(frames)])
    assert 0 < firsts.sum() < len(frames)  # frames with several instances
    ours = np.asarray(evaluation.methods["ours"].seconds)
    icp = np.asarray(evaluation.methods["icp"].seconds)
    assert ((ours >= 100.0) == firsts).all(), (ours, firsts)
    assert (icp < 100.0).all(), icp


def test_whole_masks_give_every_method_every_pixel_of_the_mask(trained, tmp_path, monkeypatch):
    """``--whole-masks``: each estimate of a learned method and each ICP baseline run gets
    every valid pixel of its instance (the count from the mask and millimetre depth PNGs,
    read by PIL; these masks are smaller than REFINE_POINTS, so the baseline's sample is
    the whole mask), and metrics.json and report.md say so; without it they get the
    model's crop size."""
    from mask_oracle import valid_mask_pixels

    import catpose.eval.evaluate as evaluate_module
    from catpose.data import ObjectCropDataset
    from catpose.pipeline import REFINE_POINTS, PoseEstimator

    data, run = trained
    learned, baseline = [], []
    estimate, icp = PoseEstimator.estimate_points, evaluate_module.icp_baseline

    def estimate_spy(self, observed, *args, **kwargs):
        learned.append(observed.shape[0])
        return estimate(self, observed, *args, **kwargs)

    def icp_spy(mesh, points, *args, **kwargs):
        baseline.append(points.shape[0])
        return icp(mesh, points, *args, **kwargs)

    monkeypatch.setattr(PoseEstimator, "estimate_points", estimate_spy)
    monkeypatch.setattr(evaluate_module, "icp_baseline", icp_spy)
    expected = []
    for item in ObjectCropDataset(data, num_points=8):
        expected.append(valid_mask_pixels(data, item["frame"], item["instance_id"])[0].size)
    assert max(expected) <= REFINE_POINTS and min(expected) != max(expected)
    out = tmp_path / "whole"
    args = ["eval", "--data", str(data), "--model", str(run), "--methods", "ours,icp", "--quiet"]
    assert main([*args, "--out", str(out), "--whole-masks"]) == 0
    assert learned == expected and baseline == expected
    assert json.loads((out / "metrics.json").read_text())["observed_points"] == "whole mask"
    assert "observed points per instance: **whole mask**" in (out / "report.md").read_text()
    learned.clear()
    baseline.clear()
    crop = yaml.safe_load((run / "register" / "config.yaml").read_text())["data"]["num_points"]
    assert main([*args, "--out", str(tmp_path / "crops")]) == 0
    assert learned == [crop] * len(expected) and baseline == [crop] * len(expected)
    assert json.loads((tmp_path / "crops" / "metrics.json").read_text())["observed_points"] == crop


def test_workers_give_the_poses_of_one_process(trained, tmp_path):
    """``evaluate(workers=2)`` (two spawned processes, one thread each) gives every method
    the detections of the evaluation without workers (the same code and seeds; to 1e-9,
    the rounding of thread-parallel sums), and the report says how the time was measured."""
    from catpose.eval.evaluate import evaluate
    from catpose.eval.report import write_report

    data, run = trained
    methods = ("ours", "ours+rc", "icp")
    alone = evaluate(data, model=run, methods=methods, progress=False)
    pooled = evaluate(data, model=run, methods=methods, progress=False, workers=2)
    assert [t.image for t in pooled.truths] == [t.image for t in alone.truths]
    for name in methods:
        one, two = alone.methods[name].detections, pooled.methods[name].detections
        assert len(one) == len(two) == len(alone.truths)
        for a, b in zip(one, two, strict=True):
            # the same up to the rounding of thread-parallel sums (one thread or two)
            assert np.allclose(a.srt, b.srt, rtol=0.0, atol=1e-9)
            assert np.allclose(a.size, b.size, rtol=0.0, atol=1e-9)
            assert abs(a.score - b.score) <= 1e-9
        assert len(pooled.methods[name].seconds) == len(alone.truths)
    metrics = write_report(pooled, tmp_path / "pooled", data, run)
    assert metrics["workers"] == 2
    assert "**2 worker processes**" in (tmp_path / "pooled" / "report.md").read_text()


def test_estimate_frame_with_workers_gives_the_same_poses(trained):
    """A frame's instances estimated side by side in workers: the poses, sizes and scores
    of the estimator's own loop; workers not holding the estimator are refused."""
    from catpose.errors import ConfigError
    from catpose.geometry import Intrinsics
    from catpose.io.depth import read_depth_image
    from catpose.io.nocs import read_nocs_mask
    from catpose.pipeline import PoseEstimator
    from catpose.workers import EstimatorWorkers

    data, run = trained
    depth = torch.from_numpy(read_depth_image(data / "0000_depth.png"))
    mask = torch.from_numpy(read_nocs_mask(data / "0000_mask.png").astype(np.int64))
    camera = json.loads((data / "0000_gt.json").read_text())["intrinsics"]
    intrinsics = Intrinsics(*(camera[k] for k in ("fx", "fy", "cx", "cy", "width", "height")))
    ids = sorted(int(i) for i in torch.unique(mask) if int(i) not in (0, 255))
    assert len(ids) >= 2
    categories = {i: ("mug" if n % 2 else "can") for n, i in enumerate(ids)}
    estimator = PoseEstimator.from_checkpoint(run, refine="rc")
    alone = estimator.estimate_frame(depth, mask, intrinsics, categories, seed=3)
    with EstimatorWorkers({"rc": estimator}, processes=2) as workers:
        pooled = estimator.estimate_frame(depth, mask, intrinsics, categories, 3, workers)
        other = PoseEstimator.from_checkpoint(run, refine="icp")
        with pytest.raises(ConfigError, match="do not hold this estimator"):
            other.estimate_frame(depth, mask, intrinsics, categories, workers=workers)
    assert pooled.failures == alone.failures and list(pooled.poses) == list(alone.poses)
    for instance, pose in alone.poses.items():
        twin = pooled.poses[instance]
        close = {"rtol": 0.0, "atol": 1e-9}
        assert torch.allclose(twin.similarity.matrix(), pose.similarity.matrix(), **close)
        assert torch.allclose(twin.size, pose.size, **close)
        assert abs(twin.score - pose.score) <= 1e-9
        assert torch.allclose(twin.mesh.vertices, pose.mesh.vertices, **close)
