"""`lprbench info`: statistics on a fixture folder against brute-force references, the file-size check and the
CLI through lprbench.cli.main."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

import lprbench.cli as cli
from datafixtures import OUSTER, helipr_sequence, ouster_row, pack
from lprbench.data import load_dataset
from lprbench.data.info import dataset_info

T0 = 1_690_000_000_000_000_000


def _circle(n, radius=30.0, centre=(0.0, 0.0)):
    """n positions 1 m of arc apart on a circle (1 scan per second), headings tangent."""
    a = np.arange(n) / radius
    xy = np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)], axis=1)
    return np.concatenate([xy, np.zeros((n, 1))], axis=1), a + math.pi / 2


def _write(root, name, positions, yaws, missing_gt=()):
    stamps = [T0 + i * 1_000_000_000 for i in range(len(positions))]
    keep = [i for i in range(len(positions)) if i not in set(missing_gt)]
    quats = [(0.0, 0.0, math.sin(yaws[i] / 2), math.cos(yaws[i] / 2)) for i in keep]
    helipr_sequence(root, name, stamps, quats, [tuple(positions[i]) for i in keep],
                    [[ouster_row(1.0, 0.0, 0.0)] for _ in stamps], gt_stamps_ns=[stamps[i] for i in keep])
    return np.array(keep)


def _keyframes(positions, d=3.0):
    kept = [0]
    for i in range(1, len(positions)):
        if np.linalg.norm(positions[i] - positions[kept[-1]]) > d:
            kept.append(i)
    return kept


def _fixture(tmp_path):
    p1, y1 = _circle(250)  # 1.3 laps: the last ~60 scans come back over the first ones
    p2, y2 = _circle(120, centre=(8.0, 0.0))  # near the first session's circle for part of the way
    keep1 = _write(tmp_path, "Roundabout01", p1, y1, missing_gt=(10, 11, 12))
    keep2 = _write(tmp_path, "Roundabout02", p2, y2)
    return (p1[keep1], keep1.astype(float)), (p2[keep2], keep2.astype(float))


def test_info_statistics_match_brute_force(tmp_path):
    (p1, t1), (p2, t2) = _fixture(tmp_path)
    info = dataset_info(load_dataset(f"helipr:{tmp_path}:ouster?sessions=Roundabout01,Roundabout02"))
    s1, s2 = info["sessions"]
    assert (s1["scans"], s1["dropped_scans"], s2["scans"], s2["dropped_scans"]) == (247, 3, 120, 0)
    assert s1["fields"] == ["intensity", "reflectivity", "ring", "time"]
    assert s1["duration_s"] == 249.0 and s2["duration_s"] == 119.0
    assert math.isclose(s1["length_m"], np.linalg.norm(np.diff(p1, axis=0), axis=1).sum(), abs_tol=1e-6)

    k1, k2 = _keyframes(p1), _keyframes(p2)
    assert (s1["keyframes"], s2["keyframes"]) == (len(k1), len(k2))
    kp1, kt1, kp2 = p1[k1], t1[k1], p2[k2]
    intra = sum(any(np.linalg.norm(kp1[i] - kp1[j]) <= 10 and kt1[i] - kt1[j] > 60 for j in range(len(k1)))
                for i in range(len(k1)))
    assert intra > 0 and s1["revisits_intra"] == intra and s2["revisits_intra"] == 0
    inter1 = sum(np.min(np.linalg.norm(kp2 - p, axis=1)) <= 10 for p in kp1)
    inter2 = sum(np.min(np.linalg.norm(kp1 - p, axis=1)) <= 10 for p in kp2)
    assert 0 < inter1 < len(k1) and (s1["revisits_inter"], s2["revisits_inter"]) == (inter1, inter2)
    assert info["revisits_inter"] == inter1 + inter2
    assert info["files_checked"] == 370 and info["bad_files"] == [] and info["empty_files"] == []


def test_cli_info_json(tmp_path, capsys, monkeypatch):
    _fixture(tmp_path)
    monkeypatch.setattr(cli, "COMMANDS", ("info",))  # this area's command only, whatever else is registered
    spec = f"helipr:{tmp_path}:ouster?sessions=Roundabout01,Roundabout02"
    assert cli.main(["info", spec, "--json"]) == 0
    out = capsys.readouterr()
    info = json.loads(out.out)  # stdout holds only the JSON
    for key in ("spec", "name", "hash", "params", "sessions", "revisits_inter", "bad_files", "files_checked"):
        assert key in info
    for key in ("name", "sensor", "scans", "keyframes", "duration_s", "length_m", "dropped_scans", "fields",
                "revisits_intra", "revisits_inter"):
        assert key in info["sessions"][0]
    assert all(isinstance(info["sessions"][0][k], int) for k in ("scans", "keyframes", "dropped_scans",
                                                                 "revisits_intra", "revisits_inter"))
    assert info["spec"] == spec and info["name"] == "helipr-Roundabout-O"
    assert "no pose" not in out.out

    assert cli.main(["info", spec]) == 0
    table = capsys.readouterr().out
    assert "Roundabout01" in table and "revisits between sessions" in table


def test_cli_info_lists_bad_files_and_fails(tmp_path, capsys, monkeypatch):
    _fixture(tmp_path)
    monkeypatch.setattr(cli, "COMMANDS", ("info",))
    folder = tmp_path / "Roundabout02" / "LiDAR" / "Ouster"
    files = sorted(folder.iterdir())
    files[5].write_bytes(pack(OUSTER, [ouster_row(1, 1, 1)]) + b"\x01\x02")
    files[6].write_bytes(b"")
    assert cli.main(["info", f"helipr:{tmp_path}/Roundabout02", "--json"]) == 3
    out = capsys.readouterr()
    info = json.loads(out.out)
    assert [b["file"] for b in info["bad_files"]] == [str(files[5])]
    assert "not a multiple of the 26-byte record" in info["bad_files"][0]["problem"]
    assert info["empty_files"] == [str(files[6])]
    assert files[5].name in out.err and "1 bad scan file" in out.err


def test_cli_reports_bad_data_in_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cli, "COMMANDS", ("info",))
    assert cli.main(["info", f"nclt:{tmp_path}/missing"]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no such folder" in err and "Traceback" not in err
    assert cli.main(["info", "nope:/x"]) == 2


@pytest.mark.parametrize("spec", ["helipr:{root}/Roundabout01?accumulate=on&reference=middle&window=3",
                                  "helipr:{root}/Roundabout01?keyframe=10"])
def test_info_follows_the_generic_options(tmp_path, spec):
    (p1, _), _ = _fixture(tmp_path)
    info = dataset_info(load_dataset(spec.format(root=tmp_path)))
    s = info["sessions"][0]
    if "keyframe=10" in spec:
        assert s["keyframes"] == len(_keyframes(p1, 10.0)) and not s["accumulated"]
    else:
        assert s["accumulated"] and info["params"]["submap_reference"] == "middle"
        assert info["params"]["submap_window"] == 3.0


def test_cli_warnings_go_to_stderr_in_a_real_process(tmp_path):
    _fixture(tmp_path)
    code = "import sys, lprbench.cli as c; c.COMMANDS = ('info',); sys.exit(c.main(sys.argv[1:]))"
    spec = f"helipr:{tmp_path}/Roundabout01"
    done = subprocess.run([sys.executable, "-c", code, "info", spec, "--json"], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["sessions"][0]["dropped_scans"] == 3
    assert "3 of 250 scans have no pose" in done.stderr
