"""The machine line at the top of every results file names the CPU model (figures move with it)."""

from april.results import cpu_model, machine


def test_cpu_model_reads_the_model_name(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC 7B13\nflags\t: fpu\n")
    assert cpu_model(str(info)) == "AMD EPYC 7B13"


def test_cpu_model_without_cpuinfo_falls_back(tmp_path):
    got = cpu_model(str(tmp_path / "missing"))
    assert got and "model name" not in got


def test_machine_line_holds_the_cpu_model():
    line = machine()
    assert f", {cpu_model()}, " in line
    assert " cores" in line


def test_machine_line_names_the_torch_kernels_once_torch_is_loaded():
    import torch

    assert f"torch {torch.__version__} (" in machine()
    assert f", {torch.backends.cpu.get_cpu_capability()} kernels)" in machine()


def test_results_doc_summary_is_what_the_results_files_say():
    """docs/results.md's summary block is made from results/table{2,3}.json (python -m april.results_summary)."""
    from april.results_summary import DOC, render, summary

    doc = DOC.read_text()
    assert render(doc, summary()) == doc, "stale: run `python -m april.results_summary`"


def test_results_summary_judges_a_test_split_table_and_names_an_old_one(tmp_path):
    import json

    from april.results_summary import summary

    row = dict(input="gt", n=None, m=None, omega=None, budget="paper", paper=3.1, mean_len=2.5, ci_low=2.4,
               ci_high=2.6, std_len=0.05, success=1.0, seeds=5, sim_episodes=15.0)  # fmt: skip
    claim = dict(claim="gt < (6,6) ω=1.0", paper=[3.1, 12.42], a_mean=2.5, b_mean=3.4, diff=-0.9, ci_low=-1.1,
                 ci_high=-0.7, p_improve=1.0, verdict="holds")  # fmt: skip
    meta = {
        "split": "test",
        "test_seeds": {"first": 10000, "count": 100},
        "command": "c",
        "date": "2026-12-17",
    }
    (tmp_path / "table2.json").write_text(
        json.dumps({"meta": meta, "rows": [row], "claims": [claim], "seeds": 5})
    )
    (tmp_path / "table3.json").write_text(
        json.dumps({"meta": {"date": "2026-12-15"}, "rows": [], "seeds": 3})
    )
    text = summary(tmp_path)
    # a claim judged before issue 34 (no `method`) names its interval so
    assert (
        "| T2: gt < (6,6) ω=1.0 | 3.10 < 12.42 | 2.50, 3.40; -0.90 [-1.10, -0.70], 1.00 | "
        "crossed bootstrap (before issue 34) | **holds** |"
    ) in text
    assert "| 2 | gt | 3.10 | 2.50 [2.40, 2.60] | 0.05 | 1.00 | 5 | 15 |" in text
    assert "Table 3 (reach_obstacle)" in text and "before the test split existed" in text
    assert "T3:" not in text


def test_results_summary_gives_the_atlas_claims_with_their_env_and_the_fresh_check(tmp_path):
    import json

    from april.results_summary import summary

    meta = {"split": "test", "test_seeds": {"first": 10000, "count": 100}, "command": "april reproduce --atlas",
            "date": "2026-12-25T08:00:00Z"}  # fmt: skip
    claim = dict(claim="(12,6) ω=1.0 < (6,6) ω=1.0 [latent budget]", a_mean=9.5, b_mean=10.5, diff=-1.0,
                 ci_low=-1.8, ci_high=-0.2, p_improve=0.97, verdict="holds", method="paired t over seeds")  # fmt: skip
    reach = dict(claim="(6,6) ω=0.1 < (6,6) ω=0.0", a_mean=5.0, b_mean=44.0, diff=-39.0, ci_low=-41.0,
                 ci_high=-37.0, p_improve=1.0, verdict="holds", method="paired t over seeds")  # fmt: skip
    points = [{"env": "reach"}] * 7 + [{"env": "reach_obstacle"}] * 6
    (tmp_path / "atlas.json").write_text(json.dumps({"meta": meta, "points": points, "claims": [reach, claim],
                                                     "seeds": 5}))  # fmt: skip
    rows = [dict(policy=p, resets=r, episodes=300 if r == "fresh" else 100, mean_len=v, ci_low=v - 0.5,
                 ci_high=v + 0.5, success=1.0) for p, v in (("gt", 2.6), ("oracle", 2.1)) for r in ("fresh", "test")]  # fmt: skip
    (tmp_path / "fresh.json").write_text(json.dumps({"meta": {"command": "april bench fresh", "date": "2026-12-25"},
                                                     "rows": rows, "seeds": [0, 1, 2, 3, 4],
                                                     "claims": [dict(claim="gt: fresh < test", diff=0.1, ci_low=-0.2,
                                                                     ci_high=0.4, verdict="not resolved", seeds=5)]}))  # fmt: skip
    text = summary(tmp_path)
    assert (
        "| atlas (reach_obstacle): (12,6) ω=1.0 < (6,6) ω=1.0 [latent budget] | – | 9.50, 10.50; "
        "-1.00 [-1.80, -0.20], 0.97 | paired t over seeds | **holds** | [atlas](../results/atlas.md) |"
    ) in text
    assert "| atlas (reach): (6,6) ω=0.1 < (6,6) ω=0.0 |" in text
    assert "13 points × 5 seeds on the test resets 10000-10099" in text
    assert "Table 2's s̄ policy on 300 resets in no split" in text and "5 seeds" in text
    assert "| gt | 2.60 [2.10, 3.10] | 1.00 | 2.60 [2.10, 3.10] | 1.00 |" in text
    assert "| oracle | 2.10 [1.60, 2.60] |" in text
    assert "| gt: fresh < test | 0.10 [-0.20, 0.40] | not resolved | 5 |" in text


def test_every_committed_table_names_the_test_split():
    """results/table*.json (not results/archive/) come from test resets nothing was tuned on."""
    import json

    from april.results import RESULTS_DIR

    tables = sorted(p for p in RESULTS_DIR.glob("table*.json") if "_quick" not in p.name)
    assert tables, "no committed table"
    for p in tables:
        meta = json.loads(p.read_text())["meta"]
        assert meta.get("split") == "test" and meta["test_seeds"]["count"] > 0, p.name


def test_every_results_file_records_the_versions_that_decide_its_figures(tmp_path):
    import json
    from importlib import metadata

    from april.results import FIGURE_PACKAGES, write_results

    jpath, mpath = write_results("probe", {"x": 1}, "body", command="april bench probe", results_dir=tmp_path)
    got = json.loads(jpath.read_text())["meta"]["versions"]
    assert set(got) == {"python", *FIGURE_PACKAGES}
    assert got["torch"] == metadata.version("torch") and got["mujoco"] == metadata.version("mujoco")
    assert f"torch {got['torch']}" in mpath.read_text()
