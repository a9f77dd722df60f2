"""The report reads run folders only, keeps the paper's order, marks failed and missing rows,
never averages runs of different configs or data, refuses debug runs, and says which K."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import pytest
import yaml

from nemo_lab.cli.main import main as cli
from nemo_lab.core.errors import DataError
from nemo_lab.report.claims import _combine
from nemo_lab.report.cli import report
from nemo_lab.report.collect import RunRecord
from nemo_lab.report.paper import TABLES


def _run(folder, task_name, seed, metrics=None, k=10, fold=None, **config):
    (folder / ".hydra").mkdir(parents=True)
    cfg = {
        "task_name": task_name,
        "seed": seed,
        "k": k,
        "debug": None,
        "trainer": {"max_epochs": None, "max_steps": -1},
        "data": {
            "source": "synthetic",
            "folds": None if fold is None else {"count": 3, "index": fold},
        },
        "box": {"stream": "rnn", "size": {"hidden_dim": 64}},
        **config,
    }
    (folder / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
    if metrics is not None:
        payload = {"experiment": task_name, "seed": seed, "k": k, **metrics}
        payload["data"] = {"source": "synthetic", "videos": 10, "tracks": 40}
        (folder / "metrics.json").write_text(json.dumps(payload))


def box(
    ade: float, fde: float, fiou: float, top1: float | None = None, videos: str = "v", count=6
) -> dict:
    """A box block whose ``count`` test videos (six: the fewest a verdict takes) scatter
    evenly around the given values (their pooled mean): ``top1`` defaults to ``ade`` (a point
    row's one forecast)."""
    top1 = ade if top1 is None else top1
    values = {
        "ade_px": ade,
        "fde_px": fde,
        "fiou": fiou,
        "ade_px_top1": top1,
        "fde_px_top1": fde,
        "fiou_top1": fiou,
    }
    per_video = {
        f"{videos}{i}": {
            "windows": 10,
            **{k: v + (i - (count - 1) / 2) * 0.01 * abs(v) for k, v in values.items()},
        }
        for i in range(count)
    }
    return {"box": {**values, "nll": None, "flow": True, "per_video": per_video}}


def test_report_tabulates_marks_failures_and_checks_claims(tmp_path):
    sweep = tmp_path / "multirun"
    n = 0
    for seed in (0, 1):
        _run(sweep / str(n), "const_vel", seed, box(40.0, 120.0, 0.30))
        _run(sweep / str(n + 1), "const_vel_scaled", seed, box(40.0, 120.0, 0.35))
        _run(sweep / str(n + 2), "rnn_p_imu", seed, box(30.0 + seed, 90.0, 0.40, top1=35.0))
        _run(sweep / str(n + 3), "rnn_p_orb", seed, box(35.0, 95.0, 0.38, top1=45.0))
        _run(sweep / str(n + 4), "ridge", seed, box(33.0, 100.0, 0.39))
        n += 5
    _run(sweep / str(n), "rnn_ae", 0)  # the deliberately failed run: no metrics.json
    out = tmp_path / "report"
    report([str(sweep)], 2, str(out))
    md = (out / "results.md").read_text()
    with (out / "results.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == len(TABLES[2].rows)
    order = [row["experiment"] for row in rows]
    assert order == [row.experiment for row in TABLES[2].rows]
    assert "RNN-AE (Ours) **FAILED**" in md and "RNN-NP **MISSING**" in md
    assert "30.50 [" in md  # the pooled mean over the two seeds, with its interval
    imu = next(r for r in rows if r["experiment"] == "rnn_p_imu")
    assert float(imu["ours ade_px std"]) == pytest.approx(0.7071, abs=1e-4)  # over the seeds
    assert "**K = 10**" in md
    claim = next(line for line in md.splitlines() if "the IMU prior is better" in line)
    assert "the paper's protocol: **holds**" in claim and "top-1: **holds**" in claim
    assert "equal K: **not resolved**" in claim  # these runs hold no equal-K values
    scaling = next(line for line in md.splitlines() if "linear box scaling" in line)
    assert "the paper's protocol: **holds**" in scaling
    assert "no metrics.json" in md
    assert "top-1, RNN-P (IMU) (beats every baseline): ade_px_top1 35 beats all" not in md
    assert "top-1, RNN-P (IMU) (**below a baseline**): ade_px_top1 35 **does not beat**" in md
    orb = "top-1, RNN-P (ORB) (**below a baseline**): ade_px_top1 45 **does not beat**"
    assert orb in md
    page = (out / "results.html").read_text()
    assert page.startswith("<!doctype html>") and "data:image/png;base64," in page
    assert (out / "figures" / "paper_vs_ours_box.png").is_file()


@pytest.mark.parametrize(("limit", "debug"), [(1, True), (1.0, False), (0.5, True), (3, True)])
def test_a_run_that_tested_part_of_its_split_is_a_debug_run(limit, debug):
    """An int limit counts batches: ``limit_test_batches=1`` (one batch) had read as all."""
    run = RunRecord(Path("r"), {"trainer": {"limit_test_batches": limit}}, None, None)
    assert (run.debug == f"trainer.limit_test_batches={limit}") == debug


def test_runs_of_different_configs_are_never_averaged(tmp_path):
    """A full run, a smoke run and a fast-dev run of one row, all seed 0: not three seeds."""
    sweep = tmp_path / "runs"
    _run(sweep / "full", "rnn_ae", 0, box(30.0, 80.0, 0.5))
    _run(sweep / "smoke", "rnn_ae", 0, box(120.0, 200.0, 0.1), debug="smoke")
    _run(sweep / "fdr", "rnn_ae", 0, box(175.0, 300.0, 0.0), trainer={"fast_dev_run": True})
    _run(
        sweep / "bigger",
        "rnn_ae",
        0,
        box(28.0, 78.0, 0.5),
        box={"stream": "rnn", "size": {"hidden_dim": 512}},
    )
    _run(sweep / "cv", "const_vel", 0, box(40.0, 120.0, 0.3))
    out = tmp_path / "report"
    report([str(sweep)], 2, str(out))
    md = (out / "results.md").read_text()
    assert "fast dev run run" in md and "smoke run" in md  # left out, and said so
    assert "[protocol 1]" in md and "[protocol 2]" in md  # two configs: two lines, no average
    assert "108.33" not in md and "± 64" not in md and "108.3" not in md
    best = next(line for line in md.splitlines() if "RNN-AE is best" in line)
    assert "**not checked**" in best  # no claim across mixed protocols, nor without rivals
    report([str(sweep)], 2, str(out), allow_debug=True)
    md = (out / "results.md").read_text()
    assert "(debug: smoke)" in md and "(debug: fast dev run)" in md


def test_folds_of_one_config_are_averaged_and_k_comes_from_the_runs(tmp_path):
    sweep = tmp_path / "folds"
    for fold, ade in enumerate((10.0, 20.0, 30.0)):
        own = f"fold{fold}-"  # each fold tests its own sequences
        _run(sweep / f"f{fold}", "rnn_ae", 0, box(ade, 50.0, 0.5, videos=own), k=20, fold=fold)
        cv = box(40.0, 90.0, 0.3, videos=own)
        _run(sweep / f"c{fold}", "const_vel", 0, cv, k=20, fold=fold)
    out = tmp_path / "report"
    report([str(sweep)], 2, str(out))
    md = (out / "results.md").read_text()
    assert "20.00 [" in md and "**K = 20**" in md and "seeds x folds" in md
    with (out / "results.csv").open() as handle:
        ours = next(r for r in csv.DictReader(handle) if r["experiment"] == "rnn_ae")
    assert float(ours["ours ade_px std"]) == pytest.approx(10.0)  # over the folds


def test_rows_that_tested_other_videos_are_marked_and_never_set_side_by_side(tmp_path):
    """Two rows run on other folds pool over other test videos. Before, the report set them
    side by side without a word: a ratio to Const-Vel, a claim's verdict and "beats all" over
    videos one of them never tested."""
    sweep = tmp_path / "folds"
    for fold in (0, 1, 2):
        own = f"fold{fold}-"
        _run(sweep / f"c{fold}", "const_vel", 0, box(40.0 + fold, 90.0, 0.3, videos=own), fold=fold)
        imu = box(20.0 + fold, 50.0, 0.5, videos=own)
        _run(sweep / f"i{fold}", "rnn_p_imu", 0, imu, fold=fold)
    _run(sweep / "o0", "rnn_p_orb", 0, box(30.0, 60.0, 0.4, videos="fold0-"), fold=0)
    _run(sweep / "r0", "ridge", 0, box(10.0, 20.0, 0.6, videos="fold0-"), fold=0)
    out = tmp_path / "report"
    report([str(sweep)], 2, str(out))
    md = (out / "results.md").read_text()
    orb = next(line for line in md.splitlines() if line.startswith("| RNN-P (ORB)"))
    assert "**PARTIAL** (6 of 18 test videos)" in orb
    assert orb.split(" | ")[3] == "-"  # no ratio to Const-Vel over other videos
    assert next(line for line in md.splitlines() if line.startswith("| RNN-P (IMU) |"))
    claim = next(line for line in md.splitlines() if "the IMU prior is better" in line)
    assert "top-1: **not checked** (the rows tested different test videos (18 and 6, 6 in" in claim
    imu = next(line for line in md.splitlines() if line.startswith("- top-1, RNN-P (IMU)"))
    assert "(beats every baseline compared)" in imu
    assert "not compared with Ridge (ours, not in the paper) (other test videos)" in imu
    with (out / "results.csv").open() as handle:
        status = {r["experiment"]: r["status"] for r in csv.DictReader(handle)}
    assert status["rnn_p_orb"] == status["ridge"] == "PARTIAL" and status["rnn_p_imu"] == "ok"


@pytest.mark.parametrize(
    ("count", "verdict"), [(2, "not resolved"), (5, "not resolved"), (6, "holds")]
)
def test_a_claim_on_fewer_than_six_test_videos_gets_no_verdict(tmp_path, count, verdict):
    """Before, every video favouring one row made its interval exclude 0, and so a verdict,
    from as few as 2 videos (1 time in 2 by chance)."""
    for seed in (0, 1):
        _run(tmp_path / f"i{seed}", "rnn_p_imu", seed, box(30.0, 90.0, 0.40, count=count))
        _run(tmp_path / f"o{seed}", "rnn_p_orb", seed, box(35.0, 95.0, 0.38, count=count))
    report([str(tmp_path)], 2, str(tmp_path / "report"))
    md = (tmp_path / "report" / "results.md").read_text()
    claim = next(line for line in md.splitlines() if "the IMU prior is better" in line)
    assert f"top-1: **{verdict}**" in claim
    assert (f"over {count} test videos (a verdict needs 6)" in claim) == (count < 6)


def test_empty_and_missing_inputs_are_errors(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no run folder inside"):
        report([str(tmp_path / "empty")], None, str(tmp_path / "out"))
    assert cli(["report", f"runs={tmp_path / 'nowhere'}", f"out={tmp_path / 'out'}"]) == 1
    assert "no such run or multirun folder" in capsys.readouterr().err
    only_debug = tmp_path / "debug"
    _run(only_debug / "0", "rnn_ae", 0, box(1.0, 2.0, 0.5), debug="smoke")
    assert cli(["report", f"runs={only_debug}", "table=2", f"out={tmp_path / 'o2'}"]) == 1
    assert "1 left out (" in (err := capsys.readouterr().err) and "smoke run (allow_debug" in err
    evaluated = tmp_path / "evaluated"
    _run(evaluated / "0", "rnn_ae", None, box(1.0, 2.0, 0.5), data=None)  # eval's config
    payload = json.loads((evaluated / "0" / "metrics.json").read_text())
    payload["evaluated"] = {"ckpt": "RUN/checkpoints/final.ckpt", "split": "test"}
    (evaluated / "0" / "metrics.json").write_text(json.dumps(payload))
    assert cli(["report", f"runs={evaluated}", "allow_debug=true", f"out={tmp_path / 'o3'}"]) == 1
    assert "an evaluation (nemo-lab eval), not a training run" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("setting", "says"),
    [("table=3", "table: 3"), *[(f"wall_time_s={v}", v) for v in ("-5", "nan", "inf")]],
)
def test_report_settings_no_sweep_can_have_are_refused_before_writing(
    tmp_path, capsys, setting, says
):
    """A negative, NaN or infinite wall clock went into the provenance as "-0.1 min"."""
    _run(tmp_path / "runs" / "0", "rnn_ae", 0, box(1.0, 2.0, 0.5))
    out = tmp_path / "out"
    assert cli(["report", f"runs={tmp_path / 'runs'}", f"out={out}", setting]) == 1
    assert says in capsys.readouterr().err and not out.exists()


def test_a_table_whose_runs_cannot_be_shown_is_named_beside_the_table_written(tmp_path, caplog):
    """Before: a Table I debug run beside a Table II run failed the whole report."""
    _run(tmp_path / "runs" / "0", "rnn_ae", 0, box(1.0, 2.0, 0.5))
    _run(
        tmp_path / "runs" / "1",
        "ego_rnn_ae",
        0,
        {"ego": {"ade_m": 0.2, "fde_m": 0.5}},
        debug="smoke",
    )
    with caplog.at_level("WARNING", logger="nemo_lab.report.cli"):
        written = report([str(tmp_path / "runs")], None, str(tmp_path / "out"))
    assert [p.name for p in written] == [f"results_table2.{s}" for s in ("md", "csv", "html")]
    assert "no run of Table 1 to show, 1 left out" in caplog.text and "smoke run" in caplog.text


@pytest.mark.parametrize(
    ("damage", "says"),
    [
        (lambda m: [m], r"metrics\.json: file: holds a list"),
        (lambda m: {**m, "box": {**m["box"], "ade_px": "NaN"}}, r"box\.ade_px: str 'NaN'"),
        (lambda m: {**m, "box": [1.0]}, r"box: list"),
        (lambda m: {k: v for k, v in m.items() if k != "k"}, r"k: missing"),
        (lambda m: {**m, "seed": "0"}, r"seed: str '0'"),
        (lambda m: {**m, "min_error_vs_k": {"box": {"min_ade": [1.0, "x"]}}}, r"min_ade: str"),
        # the figure draws both curves: a KeyError traceback before
        (lambda m: {**m, "min_error_vs_k": {"box": {"min_ade": [1.0]}}}, r"box\.min_fde: None"),
        (lambda m: {**m, "box": {**m["box"], "per_video": {"v": {"windows": None}}}}, "windows"),
        # before: a KeyError, a ZeroDivisionError, a video counted as 2 of 2.5 windows
        (lambda m: {**m, "box": {**m["box"], "per_video": {"v": {"fiou": 0.5}}}}, r"v\.windows"),
        (lambda m: _each_video(m, windows=0), r"v0\.windows: 0 \(expected a value in \[1,"),
        (lambda m: _each_video(m, windows=2.5), r"v0\.windows: float"),
        (lambda m: {**m, "runtime_s": None}, r"runtime_s: NoneType"),  # before: a TypeError
        (lambda m: {**m, "data": {**m["data"], "generator": 3}}, r"data\.generator: int"),
    ],
)
def test_a_metrics_file_of_the_wrong_shape_is_named_not_averaged(tmp_path, capsys, damage, says):
    """A run whose metrics.json parses but holds a field of the wrong type is an error naming
    file and field (before: a traceback, or a row silently averaged over fewer runs)."""
    for seed in (0, 1):
        _run(tmp_path / "runs" / str(seed), "rnn_np", seed, box(20.0 + seed, 50.0, 0.5))
    path = tmp_path / "runs" / "1" / "metrics.json"
    path.write_text(json.dumps(damage(json.loads(path.read_text()))))
    assert cli(["report", f"runs={tmp_path / 'runs'}", f"out={tmp_path / 'out'}"]) == 1
    err = capsys.readouterr().err
    assert str(path) in err and "Traceback" not in err
    assert re.search(says, err), err
    assert not (tmp_path / "out").exists()


def _each_video(metrics: dict, **values) -> dict:
    per_video = {v: {**e, **values} for v, e in metrics["box"]["per_video"].items()}
    return {**metrics, "box": {**metrics["box"], "per_video": per_video}}


def test_a_video_a_metric_was_not_scored_on_is_left_out_of_its_breakdown(tmp_path):
    """A per-video value may be null (the NLL of a mixture whose modes carry no covariance);
    the per-sequence table had raised a TypeError averaging it."""
    for seed in (0, 1):
        metrics = box(20.0 + seed, 50.0, 0.5)
        metrics["box"]["per_video"]["v0"]["ade_px_top1"] = None if seed else 30.0
        _run(tmp_path / "runs" / str(seed), "rnn_np", seed, metrics)
    report([str(tmp_path / "runs")], 2, str(tmp_path / "out"))
    text = (tmp_path / "out" / "results.md").read_text()
    assert "| v0 | 10 | 16.7% | 30.00 |" in text  # seed 0's value alone, not a mean with null


def test_a_config_that_is_not_a_mapping_is_named(tmp_path, capsys):
    _run(tmp_path / "runs" / "0", "rnn_np", 0, box(20.0, 50.0, 0.5))
    (tmp_path / "runs" / "0" / ".hydra" / "config.yaml").write_text("- a\n- list\n")
    assert cli(["report", f"runs={tmp_path / 'runs'}", f"out={tmp_path / 'out'}"]) == 1
    assert "config.yaml: file: holds a list" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("damage", "says"),
    [  # before: a ValueError, TypeError or AttributeError traceback
        ({"seed": "x"}, r"config\.yaml: seed: str 'x'"),
        ({"seed": None}, r"config\.yaml: seed: null \(expected the seed"),
        ({"task_name": ["rnn_np"]}, r"task_name: list"),
        ({"data": "synthetic"}, r"config\.yaml: data: str"),
        ({"data": {"source": "synthetic", "folds": 3}}, r"data\.folds: int"),
        ({"trainer": {"max_epochs": "8"}}, r"trainer\.max_epochs: str"),
        ({"error": {"experiment": ["rnn_np"], "error": "boom"}}, r"error\.json: experiment"),
    ],
)
def test_a_config_field_of_the_wrong_type_is_named(tmp_path, capsys, damage, says):
    damage = dict(damage)  # the parameter itself is shared
    failure = damage.pop("error", None)
    _run(tmp_path / "runs" / "0", "rnn_np", 0, box(20.0, 50.0, 0.5))
    _run(tmp_path / "runs" / "1", "rnn_np", 1, None if failure else box(21.0, 50.0, 0.5))
    config = tmp_path / "runs" / "1" / ".hydra" / "config.yaml"
    config.write_text(yaml.safe_dump({**yaml.safe_load(config.read_text()), **damage}))
    if failure:
        (tmp_path / "runs" / "1" / "error.json").write_text(json.dumps(failure))
    assert cli(["report", f"runs={tmp_path / 'runs'}", f"out={tmp_path / 'out'}"]) == 1
    err = capsys.readouterr().err
    assert re.search(says, err) and "Traceback" not in err, err


def test_the_run_shown_is_the_lowest_seed_and_fold_whatever_the_job_number(tmp_path):
    from nemo_lab.report.aggregate import Group
    from nemo_lab.report.collect import find_runs

    for job, (seed, fold) in enumerate(((1, 0), (0, 1), (0, 2), (1, 1))):
        _run(tmp_path / str(job + 8), "rnn_ae", seed, box(20.0, 50.0, 0.5), fold=fold)
    group = Group("rnn_ae", find_runs([str(tmp_path)]))
    assert group.first.folder.name == "9"  # seed 0, fold 1; "10" (fold 2) sorts first as text


@pytest.mark.parametrize(
    ("signs", "verdict"),
    [
        ([1, 1], "holds"),
        ([-1, -1], "does not hold"),
        ([1, 0], "partly"),
        ([-1, -1, 0], "partly fails"),  # was "not resolved": it hid two measures against
        ([1, -1], "mixed"),  # was "partly": it hid the measure against
        ([0, 0], "not resolved"),
        ([], "not resolved"),
    ],
)
def test_claim_verdict_names_every_measure_against_it(signs, verdict):
    assert _combine(signs) == verdict
