"""The pipeline end to end on small in-memory worlds: run folders, score == run, protocols, bad input."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from engine_worlds import FakeDataset, ToyConfig, ToyL2, loop_session, pillar_world, small_dataset

from lprbench import pipeline, results
from lprbench.cache import Cache
from lprbench.cli import run as run_cli
from lprbench.cli import score as score_cli
from lprbench.errors import DataError, UsageError
from lprbench.methods.registry import create_method
from lprbench.protocols.registry import PROTOCOLS, create_protocol

HERE = Path(__file__).resolve().parent


def strict_json(path: Path):
    """json.load that refuses NaN / Infinity (which are not JSON)."""
    def refuse(token):
        raise AssertionError(f"{path} holds {token}")

    return json.loads(path.read_text(), parse_constant=refuse)


@pytest.fixture(scope="module")
def dataset():
    return small_dataset(sessions=2, samples=80, laps=2.0)


@pytest.fixture
def dirs(tmp_path):
    return Cache(tmp_path / "cache"), tmp_path / "results"


def quiet(_):
    """An echo that prints nothing."""


def test_run_writes_a_complete_run_folder(dataset, dirs):
    cache, out = dirs
    folder = pipeline.run(ToyL2(), "intra", dataset, out=out, cache=cache, command=["test"], progress=False,
                          echo=quiet)
    assert folder.parent == out / f"{dataset.name}-{dataset.hash[:8]}" / "toy" / "intra"  # name + manifest hash
    assert sorted(p.name for p in folder.iterdir()) == ["config.json", "metrics.json", "records", "run.log"]
    assert (folder.parent / "latest").resolve() == folder.resolve()
    metrics = strict_json(folder / "metrics.json")
    assert {"protocol", "convention", "method", "dataset", "pairs", "average"} <= set(metrics)
    assert metrics["protocol"] == "intra" and metrics["convention"] == "imlpr" and metrics["method"] == "toy"
    assert [(p["database"], p["query"]) for p in metrics["pairs"]] == [("s0", "s0"), ("s1", "s1")]
    assert all(p["queries_evaluated"] > 0 for p in metrics["pairs"])
    config = strict_json(folder / "config.json")
    assert {"command", "created", "versions", "method", "protocol", "convention", "datasets",
            "descriptors"} <= set(config)
    assert config["protocol"]["name"] == "intra" and config["protocol"]["positives"] == {"positives": "distance"}
    assert {"start_skip_s": 90.0, "exclude_s": 60.0, "radius": 10.0, "positives": "distance"}.items() \
        <= config["protocol"]["config"].items()
    assert all(p["positives"] == "distance" for p in metrics["pairs"])
    assert config["method"]["method"] == "toy" and config["method"]["config"]["bins"] == 16
    assert config["datasets"][0]["hash"] == dataset.hash and config["versions"]["lprbench"]
    assert config["versions"]["numba"]  # it compiles the normal ratio's k-NN
    assert config["descriptors"][0]["key"] and Path(config["descriptors"][0]["path"]).is_dir()
    assert (folder / "records" / "s0__s0" / "pair.json").is_file()
    assert "command: test" in (folder / "run.log").read_text()


def test_run_folders_are_never_overwritten(dataset, dirs, monkeypatch):
    cache, out = dirs
    monkeypatch.setattr(results.time, "strftime", lambda fmt, *a: "20250101-000000")
    first = pipeline.run(ToyL2(), "inter", dataset, out=out, cache=cache, progress=False, echo=quiet)
    second = pipeline.run(ToyL2(), "inter", dataset, out=out, cache=cache, progress=False, echo=quiet)
    assert first.name == "20250101-000000" and second.name == "20250101-000000-2"
    assert (first / "metrics.json").is_file() and (second / "metrics.json").is_file()
    assert os.readlink(first.parent / "latest") == second.name


@pytest.mark.parametrize("protocol", ["intra", "inter", "thresholds"])
def test_score_gives_the_numbers_of_run(dataset, dirs, protocol):
    cache, out = dirs
    ran = pipeline.run(ToyL2(), protocol, dataset, out=out, cache=cache, progress=False, echo=quiet)
    entry = Path(strict_json(ran / "config.json")["descriptors"][0]["path"])
    exported = out.parent / "exported"
    exported.mkdir()
    for name in ("descriptors.npy", "meta.csv"):  # what another tool would hand over: no schema.json
        shutil.copy(entry / name, exported / name)
    for source in (entry, exported):
        scored = pipeline.score(source, protocol, out=out, echo=quiet)
        a, b = strict_json(ran / "metrics.json"), strict_json(scored / "metrics.json")
        assert a["pairs"] == b["pairs"] and a["average"] == b["average"]


def test_score_uses_the_methods_own_search_recorded_in_the_schema(dataset, dirs):
    cache, out = dirs
    sc = create_method("scancontext")
    ran = pipeline.run(sc, "inter", dataset, out=out, cache=cache, progress=False, echo=quiet)
    entry = Path(strict_json(ran / "config.json")["descriptors"][0]["path"])
    scored = pipeline.score(entry, "inter", out=out, echo=quiet)
    assert strict_json(ran / "metrics.json")["pairs"] == strict_json(scored / "metrics.json")["pairs"]
    assert strict_json(scored / "config.json")["method"]["search"] == "scancontext"


def test_scancontext_recognises_the_loop_revisits(dataset, dirs):
    cache, out = dirs
    folder = pipeline.run(create_method("scancontext"), "inter", dataset, out=out, cache=cache, progress=False,
                          echo=quiet)
    for pair in strict_json(folder / "metrics.json")["pairs"]:
        assert pair["recall@1"] > 0.8


def test_thresholds_rescore_every_radius_from_one_extraction(dataset, dirs):
    cache, out = dirs
    m = ToyL2()
    protocol = create_protocol("thresholds", {"radii": "3,10"})
    folder = pipeline.run(m, protocol, dataset, out=out, cache=cache, progress=False, echo=quiet)
    assert m.described == sum(len(f) for f in dataset.frames)
    pairs = strict_json(folder / "metrics.json")["pairs"]
    assert [(p["query"], p["radius"]) for p in pairs] == [("s0", 3.0), ("s1", 3.0), ("s0", 10.0), ("s1", 10.0)]
    assert sorted(p.name for p in (folder / "records").iterdir()) == ["s0__s0__r10", "s0__s0__r3", "s1__s1__r10",
                                                                      "s1__s1__r3"]
    assert pairs[0]["recall@1"] <= pairs[2]["recall@1"]  # a wider radius accepts at least as many matches


def test_thresholds_refuse_a_convention_with_its_own_radius(dataset, dirs):
    cache, out = dirs
    with pytest.raises(UsageError, match="logg3d"):
        pipeline.run(ToyL2(), "thresholds", dataset, convention="logg3d", out=out, cache=cache, progress=False,
                     echo=quiet)


def test_yaw_sweep_reports_ar1_per_angle_and_sigma(dataset, dirs):
    cache, out = dirs
    protocol = create_protocol("yaw_sweep", {"step_deg": "90"})
    folder = pipeline.run(create_method("scancontext"), protocol, dataset, out=out, cache=cache, progress=False,
                          echo=quiet)
    metrics = strict_json(folder / "metrics.json")
    yaw = metrics["yaw"]
    assert yaw["angles_deg"] == [0.0, 90.0, 180.0, 270.0] and len(yaw["ar@1"]) == 4
    assert yaw["sigma_pp"] == pytest.approx(np.std(np.array(yaw["ar@1"]) * 100))
    assert min(yaw["ar@1"]) > 0.8  # Scan Context is rotation invariant up to a sector
    assert {p["yaw_deg"] for p in metrics["pairs"]} == {0.0, 90.0, 180.0, 270.0}
    keys = {d["rotation_deg"] for d in strict_json(folder / "config.json")["descriptors"]}
    assert keys == {0.0, 90.0, 180.0, 270.0}
    with pytest.raises(UsageError, match="lprbench run"):
        pipeline.score(Path(strict_json(folder / "config.json")["descriptors"][0]["path"]), "yaw_sweep", out=out)


def test_generalization_tags_each_pair_with_its_dataset(dirs):
    cache, out = dirs
    a, b = small_dataset(sessions=1, samples=60, name="east"), small_dataset(sessions=1, samples=60, seed=4,
                                                                           name="west")
    folder = pipeline.run(ToyL2(), "generalization", [a, b], out=out, cache=cache, progress=False, echo=quiet)
    metrics = strict_json(folder / "metrics.json")
    assert [p["dataset"] for p in metrics["pairs"]] == ["east", "west"]
    assert set(metrics["datasets"]) == {"east", "west"} and folder.parent.parent.parent.name == f"east-{a.hash[:8]}+west-{b.hash[:8]}"
    with pytest.raises(UsageError, match="generalization"):
        pipeline.run(ToyL2(), "intra", [a, b], out=out, cache=cache, progress=False, echo=quiet)


def test_inter_refuses_sessions_in_different_world_frames(dirs):
    cache, out = dirs
    world = pillar_world(0)
    ds = FakeDataset("frames", [loop_session(world, "a", samples=20, pose_frame="utm"),
                                loop_session(world, "b", samples=20, pose_frame="local")])
    with pytest.raises(UsageError, match="different world frames"):
        pipeline.run(ToyL2(), "inter", ds, out=out, cache=cache, progress=False, echo=quiet)


@pytest.mark.parametrize("convention", ["imlpr", "standard", "logg3d"])
def test_a_session_without_revisits_is_stated_not_nan(dirs, convention):
    cache, out = dirs
    world = pillar_world(0)
    # half a lap at 4 s per sample: no place is passed twice
    ds = FakeDataset("oneway", [loop_session(world, "line", laps=0.5, samples=40, dt=4.0)])
    lines = []
    folder = pipeline.run(ToyL2(), "intra", ds, convention, out=out, cache=cache, progress=False,
                          echo=lines.append)
    metrics = strict_json(folder / "metrics.json")  # no NaN anywhere
    pair = metrics["pairs"][0]
    assert pair["revisits"] == 0 and pair["recall@1"] is None
    assert len(metrics["notes"]) == 1 and "no revisits" in metrics["notes"][0]
    assert any("no revisits" in line for line in lines)


def test_a_database_smaller_than_k_is_refused_with_a_clear_message(dirs):
    cache, out = dirs
    world = pillar_world(0)
    ds = FakeDataset("tiny", [loop_session(world, "a", samples=6, laps=1.0),
                              loop_session(world, "b", samples=6, laps=1.0, seed=3)])
    with pytest.raises(UsageError, match=r"database session 'a' has 6 samples, fewer than the 25"):
        pipeline.run(ToyL2(), "inter", ds, out=out, cache=cache, progress=False, echo=quiet)
    assert not any(p.is_file() for p in out.rglob("*"))


def test_unknown_protocol_and_convention_list_the_valid_ones(dataset, dirs):
    cache, out = dirs
    with pytest.raises(UsageError) as e:
        pipeline.run(ToyL2(), "intra-session", dataset, out=out, cache=cache)
    assert all(name in str(e.value) for name in PROTOCOLS)
    with pytest.raises(UsageError) as e:
        pipeline.run(ToyL2(), "intra", dataset, "paper", out=out, cache=cache)
    assert all(name in str(e.value) for name in ("imlpr", "logg3d", "pnv", "standard"))
    with pytest.raises(UsageError, match="exclude_s"):
        create_protocol("intra", {"exclude": "30"})


def test_nan_descriptors_stop_the_run_with_the_method_and_scan_named(dataset, dirs):
    cache, out = dirs
    with pytest.raises(DataError, match=r"method toy produced NaN.*frame 4 of session s0"):
        pipeline.run(ToyL2(ToyConfig(nan_at=1)), "intra", dataset, out=out, cache=cache, progress=False)
    assert not any(p.is_file() for p in out.rglob("*"))


def test_an_interrupted_run_leaves_nothing_half_written_and_the_rerun_resumes(dataset, dirs):
    cache, out = dirs
    m = ToyL2()
    m.fail_after = 25  # batches of 4: session s0 (20 batches, one chunk) is done, s1 is not
    with pytest.raises(KeyboardInterrupt):
        pipeline.run(m, "intra", dataset, out=out, cache=cache, progress=False, echo=quiet)
    assert not any(p.is_file() for p in out.rglob("*"))  # the staging folder was removed
    again = ToyL2()
    pipeline.run(again, "intra", dataset, out=out, cache=cache, progress=False, echo=quiet)
    assert 0 < again.described < sum(len(f) for f in dataset.frames)


KILL_SCRIPT = """
import sys, time
sys.path.insert(0, {here!r})
from engine_worlds import ToyL2, small_dataset
from lprbench import pipeline
from lprbench.cache import Cache

class Slow(ToyL2):
    def describe(self, scans):
        time.sleep(0.05)
        return super().describe(scans)

pipeline.run(Slow(), "intra", small_dataset(sessions=2, samples=80), out={out!r}, cache=Cache({cache!r}),
             progress=False)
"""


def test_a_killed_run_leaves_no_half_written_file(tmp_path):
    out, cache_root = tmp_path / "results", tmp_path / "cache"
    script = KILL_SCRIPT.format(here=str(HERE), out=str(out), cache=str(cache_root))
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while time.time() < deadline and not list(cache_root.rglob("chunks/*.npz")):
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # pathlib's * matches hidden names too: a chunk the kill caught mid-write is a hidden temporary file
    chunks = [p for p in cache_root.rglob("chunks/*.npz") if not p.name.startswith(".")]
    assert chunks, "the extraction never started"
    visible = [p for p in out.rglob("*") if p.is_file() and not any(part.startswith(".") for part in
                                                                     p.relative_to(out).parts)]
    assert visible == []  # only the hidden staging folder of the dead process
    for chunk in chunks:
        np.load(chunk)["descriptors"]  # every chunk under its own name is whole
    folder = pipeline.run(ToyL2(), "intra", small_dataset(sessions=2, samples=80), out=out,
                          cache=Cache(cache_root), progress=False, echo=quiet)
    assert not list(folder.parent.glob(".*.partial-*"))  # the dead run's staging folder is cleaned up
    assert not list(cache_root.rglob(".*.tmp*"))  # and the dead writer's temporary files with the entry's work folder


def _cli(module, argv):
    parser = argparse.ArgumentParser()
    module.add_parser(parser.add_subparsers())
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_run_and_score_route_settings(dataset, tmp_path, monkeypatch, capsys):
    captured = {}

    def fake_run(method, protocol, datasets, convention, out, **kw):
        captured.update(method=method, protocol=protocol, datasets=datasets, convention=convention, out=out)

    monkeypatch.setattr(pipeline, "run", fake_run)
    _cli(run_cli, ["run", "--method", "scancontext", "--protocol", "thresholds", "--dataset", "synth:town",
                   "--set", "radii=1,2", "--set", "method.candidates=4", "--set", "ring_key=occupancy",
                   "--convention", "standard", "--out", str(tmp_path)])
    assert captured["protocol"].config.radii == (1.0, 2.0)
    assert captured["method"].config.candidates == 4 and captured["method"].config.ring_key == "occupancy"
    assert captured["datasets"] == ["synth:town"] and captured["convention"].name == "standard"
    _cli(run_cli, ["run", "--method", "scancontext", "--protocol", "intra", "--dataset", "synth:town",
                   "--convention", "logg3d", "--set", "convention.skip_s=30", "--out", str(tmp_path)])
    assert captured["convention"].name == "logg3d" and captured["convention"].skip_s == 30.0
    with pytest.raises(UsageError, match="skip_s"):  # imlpr has no such setting: the valid ones are listed
        _cli(run_cli, ["run", "--method", "scancontext", "--protocol", "intra", "--dataset", "synth:town",
                       "--set", "convention.skip_s=30", "--out", str(tmp_path)])
    with pytest.raises(UsageError, match="protocol.radius"):
        _cli(run_cli, ["run", "--method", "scancontext", "--protocol", "intra", "--dataset", "x:y",
                       "--set", "radiuss=3"])
    with pytest.raises(UsageError, match="yaw sweep"):
        _cli(score_cli, ["score", "--descriptors", str(tmp_path), "--protocol", "yaw_sweep"])


def test_convention_settings_are_applied_and_recorded(dataset, dirs):
    from lprbench.metrics import configure_convention

    cache, out = dirs
    folder = pipeline.run(ToyL2(), "intra", dataset, configure_convention("logg3d", {"skip_s": "30"}), out=out,
                          cache=cache, progress=False, echo=quiet)
    config = strict_json(folder / "config.json")
    assert config["convention"]["settings"] == {"skip_s": 30.0, "fp_radius": 20.0}
    assert {p["skip_s"] for p in config["convention"]["pairs"]} == {30.0}  # the window the pairs were scored with


def test_a_pair_with_no_evaluated_query_says_which_skip_removed_them():
    """A session shorter than intra's 90 s start skip has no evaluated query: the note must say so, not claim that
    the data has no revisits (the reader would conclude the route never loops)."""
    from types import SimpleNamespace

    from lprbench.pipeline import _pair_notes

    def pair(name, skipped):
        return SimpleNamespace(record_name=name, metrics={"queries_evaluated": 0, "radius": 10.0,
                                                          "queries_skipped": skipped})

    short = pair("Town01__Town01", {"initial_window": 65, "no_true_neighbour": 0, "filtered_out": 0})
    loopless = pair("Town02__Town02", {"initial_window": 0, "no_true_neighbour": 40, "filtered_out": 0})
    notes = _pair_notes(SimpleNamespace(pairs=[short, loopless]))
    assert "start skip" in notes[0] and "no revisits" not in notes[0] and "initial_window: 65" in notes[0]
    assert "no revisits within 10.0 m" in notes[1] and "start skip" not in notes[1]
