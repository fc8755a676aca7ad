"""load_dataset: parameters, names, the manifest and its content hash."""

from __future__ import annotations

import json
import shutil

import pytest

from datafixtures import straight_helipr
from lprbench.data import DataParams, load_dataset
from lprbench.data.dataset import canonical_json
from lprbench.data.spec import parse_spec
from lprbench.errors import UsageError


def test_spec_grammar():
    s = parse_spec("helipr:/data/HeLiPR:ouster?sessions=Roundabout01,Roundabout02&keyframe=5")
    assert (s.dataset, s.location) == ("helipr", "/data/HeLiPR:ouster")
    assert s.options == {"sessions": "Roundabout01,Roundabout02", "keyframe": "5"}
    assert parse_spec("synth:town?sessions=3&sensor=os2-128&seed=0").options == \
        {"sessions": "3", "sensor": "os2-128", "seed": "0"}
    with pytest.raises(UsageError, match="given twice"):
        parse_spec("synth:town?seed=0&seed=1")
    with pytest.raises(UsageError, match="no location"):
        parse_spec("nclt:")


def test_defaults_and_overrides(tmp_path):
    straight_helipr(tmp_path, "Town01", 30)
    ds = load_dataset(f"helipr:{tmp_path}/Town01")
    assert ds.params == DataParams()
    assert ds.params == DataParams(3.0, 5.0, "keyframe", 0.1, 0.0, False)
    ds = load_dataset(f"helipr:{tmp_path}/Town01?keyframe=5&accumulate=on&window=2&reference=last&voxel=0.5"
                      "&stationary=0.2")
    assert ds.params == DataParams(5.0, 2.0, "last", 0.2, 0.5, True)
    assert ds.frames[0].indices.tolist() == [0, 6, 12, 18, 24]
    assert ds.frames[0].load(1).accumulated


def test_manifest_is_json_and_the_hash_follows_content_not_location(tmp_path):
    straight_helipr(tmp_path / "a", "Town01", 20)
    ds = load_dataset(f"helipr:{tmp_path}/a/Town01")
    json.loads(canonical_json(ds.manifest))
    m = ds.manifest
    assert m["params"]["keyframe_distance"] == 3.0 and m["dataset"] == "helipr"
    session = m["sessions"][0]
    assert session["scans"] == 20 and session["keyframes"] == len(ds.frames[0])
    assert session["keyframe_ids"] == [ds.frames[0].id(k) for k in range(len(ds.frames[0]))]
    assert session["adapter_params"]["pose_file"] == "global_Ouster_gt.txt"
    assert len(ds.hash) == 64 and ds.hash == load_dataset(f"helipr:{tmp_path}/a/Town01").hash

    shutil.copytree(tmp_path / "a", tmp_path / "b")
    assert load_dataset(f"helipr:{tmp_path}/b/Town01").hash == ds.hash
    assert load_dataset(f"helipr:{tmp_path}/a/Town01?keyframe=4").hash != ds.hash
    gt = tmp_path / "b" / "Town01" / "LiDAR_GT" / "global_Ouster_gt.txt"
    gt.write_text(gt.read_text().replace(" 0.0 0.0 0.0 0.0 1.0", " 0.0 0.5 0.0 0.0 1.0", 1))
    assert load_dataset(f"helipr:{tmp_path}/b/Town01").hash != ds.hash  # a pose changed
