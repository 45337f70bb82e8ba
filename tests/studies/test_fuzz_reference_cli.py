"""`pcw-allocator fuzz-reference` (studies/fuzz_reference_cli.py): the documented fuzz against the outside
reference goes in pieces, resumes where it stopped without doing anything twice, and records only a full run
into the docs."""

from __future__ import annotations

import json

import pytest

from studies import fuzz_reference_cli as cli
from studies.cli import main as pcw_main
from studies.fuzz_reference import CORPORA, case_of, key_of, step_of


def _lines(path):
    return [json.loads(t) for t in path.read_text().splitlines() if t.strip()]


def test_run_resumes_and_reports(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["fuzz-reference", "--cases", "3", "--targeted", "1", "--backends", "daqp,clarabel", "--out", str(out)]
    assert pcw_main(argv) == 0
    refs, runs = _lines(out / "reference.jsonl"), _lines(out / "run.jsonl")
    keys = {key_of(r) for r in refs}
    assert keys == {("classes", 0), ("classes", 1), ("classes", 2), ("failed_220", 0), ("barrier_nearly_failed", 0),
                    ("circle", 0)}
    assert sorted((key_of(x), x["backend"]) for x in runs) == sorted((k, b) for k in keys
                                                                     for b in ("daqp", "clarabel"))
    report = (out / "report.md").read_text()
    assert "Cases compared: 6" in report and "| daqp | failed_220 |" in report
    assert json.loads((out / "bad.json").read_text()) == {"after": []}
    capsys.readouterr()
    assert pcw_main(argv) == 0  # again: everything is there, nothing is run twice
    assert "6 cases already done" in capsys.readouterr().err
    assert len(_lines(out / "run.jsonl")) == len(runs) and len(_lines(out / "reference.jsonl")) == len(refs)
    # a before run of the same corpus: before -> after in the summary table
    assert pcw_main(["fuzz-reference", "--report-only", "--out", str(out), "--before", str(out)]) == 0
    assert "0 → 0" in (out / "report.md").read_text()


def test_a_cut_run_resumes_and_is_not_recorded_into_the_docs(tmp_path):
    out = tmp_path / "cut"
    with pytest.raises(ValueError, match="partial"):  # --minutes 0 stops before the first case
        cli.run(cli_args(out))
    assert (out / "reference.jsonl").read_text() == ""
    (out / "run.jsonl").write_text('{"corpus": "classes", "seed": 0, "backend": "daqp", "outc')  # cut mid-line
    assert cli.read_lines([out / "run.jsonl"]) == []


def cli_args(out):
    import argparse
    parser = argparse.ArgumentParser()
    cli.configure(parser)
    return parser.parse_args(["--cases", "2", "--targeted", "0", "--backends", "daqp", "--minutes", "0",
                              "--out", str(out), "--update-docs"])


def test_plan_interleaves_every_corpus():
    import argparse
    parser = argparse.ArgumentParser()
    cli.configure(parser)
    plan = cli.plan(parser.parse_args(["--cases", "100", "--targeted", "10"]))
    assert len(plan) == len(set(plan)) == 100 + 10 * (len(CORPORA) - 1)
    first = plan[:len(plan) // 2]  # a run cut half-way has sampled every corpus
    assert {c for c, _ in first} == set(CORPORA)


def test_the_judge_tells_polygons_and_the_wrench_tolerance_from_false_optimals():
    """Circle corpus seed 11 (a lifted wheel): daqp takes the circles as their inscribed polygon, so its optimum is
    above the circles' (polygon_above, by design); seed 63 (at 1 + 1e-6 of the circles' reach): dual answers
    "optimal" within the library's wrench tolerance of a wrench the reference finds out of reach by 6.1e-5 N
    (at_tolerance). Neither is a false optimal; an answer of the same cases moved off its optimum still is."""
    import numpy as np

    from studies.fuzz_reference import judge, reference_line, run_line

    for seed, backend, verdict in ((11, "daqp", "polygon_above"), (63, "dual", "at_tolerance")):
        case = case_of("circle", seed)
        ref, line, step = reference_line(case, "circle"), run_line(case, backend, None, "circle"), step_of(case)
        assert line["outcome"] == "optimal" and line["converged"], line
        assert judge(case, step, ref, line) == [verdict]
    case = case_of("circle", 11)
    ref, line, step = reference_line(case, "circle"), run_line(case, "dual", None, "circle"), step_of(case)
    assert judge(case, step, ref, line) == []  # dual solves the circles themselves
    half = dict(line, torques=list(np.array(line["torques"]) * 0.5))  # inside every limit, below the optimum
    assert judge(case, step, ref, half) == ["misses_wrench"]


def test_a_polygon_saturated_within_the_circles_reach_is_by_design():
    """A polygon backend (daqp) saturated where the circles reach the wrench: its inscribed polygon reaches
    less (polygon_saturated, by design); the same answer from an exact circle backend is a false saturation."""
    from studies.fuzz_reference import judge, reference_line, run_line

    case = case_of("circle", 11)
    ref, step = reference_line(case, "circle"), step_of(case)
    assert ref["reachable"]
    line = run_line(case, "daqp", None, "circle")
    saturated = dict(line, outcome="saturated")
    assert judge(case, step, ref, saturated) == ["polygon_saturated"]
    assert judge(case, step, ref, dict(saturated, backend="dual")) == ["false_saturated"]
