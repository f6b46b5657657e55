"""Tables 5-9, heatmaps and the report on a small synthetic dataset with known values."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mjx_quadarm.analysis import plots, report
from mjx_quadarm.analysis.tables import build_tables, cell, load_paper, t975
from mjx_quadarm import cli

METRICS = ["rms_error_m", "max_swing_deg", "max_roll_deg", "max_pitch_deg", "max_yaw_deg", "settling_time_s",
           "overshoot_pct", "steady_state_error_cm"]


def _rows(experiment, scenario, controller, mode, k_coup, m_p, l_p, speed, values, status=None, seeds=4, **other):
    """``seeds`` rows; ``values`` maps a metric to one value or one per seed."""
    out = []
    for s in range(seeds):
        r = {"experiment": experiment, "scenario": scenario, "controller": controller, "mode": mode, "k_coup": k_coup,
             "m_p": m_p, "l_p": l_p, "speed": speed, "seed": s, "status": "ok" if status is None else status[s]}
        for m in METRICS:
            v = values.get(m, 1.0)
            r[m] = v[s] if isinstance(v, (list, tuple)) else v
        r.update(other)
        out.append(r)
    return out


@pytest.fixture(scope="module")
def synthetic():
    rows = []
    # Table 5: pd settles in 10 s, mcg/none in 5 s; swing 6 vs 3
    rows += _rows("table5", "step", "pd", "none", 0.0, 0.24, 1.15, 0.0, {"settling_time_s": 10.0, "max_swing_deg": 6.0})
    rows += _rows("table5", "step", "mcg", "none", 0.0, 0.24, 1.15, 0.0, {"settling_time_s": 5.0, "max_swing_deg": 3.0})
    # Table 6 at 1.0 m/s: pd swing 40, mcg 20; one pd seed missing
    rows += _rows("table6", "figure8", "pd", "none", 0.0, 0.24, 1.15, 1.0, {"max_swing_deg": 40.0, "rms_error_m": 0.2})[:3]
    rows += _rows("table6", "figure8", "mcg", "none", 0.0, 0.24, 1.15, 1.0, {"max_swing_deg": 20.0, "rms_error_m": 0.1})
    # Table 7: pd swing 40..46; uav 30; coop 20 with one diverged seed (value 999 must not count); coop at k=0.5 ignored
    rows += _rows("table7", "figure8", "pd", "none", 0.0, 0.24, 1.15, 1.5, {"max_swing_deg": [40.0, 42.0, 44.0, 46.0]})
    rows += _rows("table7", "figure8", "mcg", "uav", 1.0, 0.24, 1.15, 1.5, {"max_swing_deg": 30.0})
    rows += _rows("table7", "figure8", "mcg", "coop", 1.0, 0.24, 1.15, 1.5, {"max_swing_deg": [20.0, 20.0, 20.0, 999.0]},
                  status=["ok", "left_domain", "ok", "diverged"])
    rows += _rows("table7", "figure8", "mcg", "coop", 0.5, 0.24, 1.15, 1.5, {"max_swing_deg": 5.0})
    # Table 8 at l_p = 1.15: mcg rms flat 0.05, pd 0.10/0.12/0.14
    for mp, prms in ((0.10, 0.10), (0.24, 0.12), (0.50, 0.14)):
        rows += _rows("table8", "square", "pd", "none", 0.0, mp, 1.15, 0.371, {"rms_error_m": prms})
        rows += _rows("table8", "square", "mcg", "coop", 1.0, mp, 1.15, 0.371, {"rms_error_m": 0.05})
    # Table 9, one point: settling none 20, arm 15, uav 12, coop 10
    for mode, st in (("none", 20.0), ("arm", 15.0), ("uav", 12.0), ("coop", 10.0)):
        rows += _rows("table9", "accel_brake", "mcg", mode, 0.0 if mode == "none" else 1.0, 0.24, 1.15, 3.0,
                      {"settling_time_s": st, "max_swing_deg": 80.0 - st})
    df = pd.DataFrame(rows)
    df.insert(0, "row", range(len(df)))
    manifest = {"n_rows": len(df) + 1, "spec": {"experiments": [{"name": f"table{n}", "seeds": [0, 1, 2, 3]}
                                                                for n in range(5, 10)]}}
    return df, manifest, {t.number: t for t in build_tables(df, manifest)}


def _ours(t, row, column):
    d = t.long[(t.long["source"] == "ours") & (t.long["row"] == row) & (t.long["column"] == column)]
    assert len(d) == 1, (row, column)
    return d.iloc[0]


def test_t_quantiles():
    assert t975(1) == pytest.approx(12.706) and t975(3) == pytest.approx(3.182)
    assert t975(60) == pytest.approx(2.000, abs=2e-3) and t975(1000) == pytest.approx(1.962, abs=1e-3)


def test_cell_mean_interval_and_counts():
    df = pd.DataFrame({"x": [1.0, 2.0, 3.0, 100.0, np.nan], "status": ["ok", "ok", "left_domain", "diverged", "ok"]})
    c = cell(df, "x", n_expected=6)
    assert c.mean == pytest.approx(2.0) and c.ci95 == pytest.approx(4.303 * 1.0 / np.sqrt(3))
    assert (c.n_used, c.n_expected, c.n_diverged, c.n_left_domain) == (3, 6, 1, 1)
    assert c.text(".2f").endswith("[3/6]")


def test_all_five_tables_are_built(synthetic):
    assert sorted(synthetic[2]) == [5, 6, 7, 8, 9]


def test_table5_cells_and_improvement(synthetic):
    t = synthetic[2][5]
    assert _ours(t, "Settling time (5%) [s]", "PD")["mean"] == pytest.approx(10.0)
    assert _ours(t, "Settling time (5%) [s]", "Improvement")["mean"] == pytest.approx(50.0)
    assert _ours(t, "Max swing angle [deg]", "Improvement")["mean"] == pytest.approx(50.0)
    row = t.display.set_index("Metric").loc["Settling time (5%) [s]"]
    assert row["PD (paper)"] == "5.08" and row["Improvement (paper)"] == "5.0%" and row["Improvement (ours)"] == "50.0%"


def test_table6_missing_rollout_is_counted(synthetic):
    t = synthetic[2][6]
    c = _ours(t, "1.00", "PD Max swing [deg]")
    assert (c["n_used"], c["n_expected"]) == (3, 4)
    assert _ours(t, "1.00", "Advantage Swing")["mean"] == pytest.approx(50.0)
    assert "[3/4]" in t.display.iloc[0]["PD Max swing [deg] (ours)"]
    assert "1 missing" in t.health


def test_table7_interval_divergence_and_k_coup(synthetic):
    t = synthetic[2][7]
    pd_c = _ours(t, "PD No Arm", "Max swing [deg]")
    assert pd_c["mean"] == pytest.approx(43.0)
    assert pd_c["ci95"] == pytest.approx(3.182 * np.std([40, 42, 44, 46], ddof=1) / 2)
    coop = _ours(t, "MCG-FBL With Arm", "Max swing [deg]")
    assert coop["mean"] == pytest.approx(20.0) and coop["n_diverged"] == 1 and coop["n_used"] == 3
    assert coop["n_left_domain"] == 1
    assert "[3/4]" in t.display.iloc[3]["Max swing [deg] (ours)"]
    assert "1 diverged" in t.health and "1 left the working domain" in t.health
    assert t.display.iloc[0]["Max swing [deg] (paper)"] == "40.68"


def test_table9_and_claims(synthetic):
    tables = synthetic[2]
    t = tables[9]
    assert _ours(t, "(0.24, 1.15) 3", "Settling [s] Coop vs None")["mean"] == pytest.approx(50.0)
    lines = report.claims(tables)
    assert "ours 50 to 50 %" in lines[0] and "agrees" in lines[0]
    # swing reductions vs pd: Table 6 50 %, Table 7 uav 100(43-30)/43 = 30.2 %, coop 53.5 % -> partly inside 40-57
    assert "30.2 to 53.5 %" in lines[1] and "partly" in lines[1]
    # rms reductions: Table 6 50 %; Table 7 rows have rms 1.0 everywhere -> 0 % -> partly inside 22.8-28.8
    assert "0.0 to 50.0 %" in lines[2] and "partly" in lines[2]
    assert "coop < uav < arm in 1 of 1 rows" in lines[3]
    assert "Arm channel feasible" in lines[4] and "not measured" in lines[4]
    assert "mcg/coop 0 %, pd 33 %" in lines[5] and "mcg varies less than pd" in lines[5]


def test_paper_csv_has_every_table():
    paper = load_paper()
    assert paper.groupby("table").size().to_dict() == {5: 12, 6: 18, 7: 15, 8: 36, 9: 48}


def test_heatmaps_and_distributions_are_drawn(tmp_path, synthetic):
    df = synthetic[0]
    grid = []
    for mp in (0.1, 0.5):
        for lp in (0.5, 2.0):
            for c, m in (("pd", "none"), ("mcg", "coop")):
                grid += _rows("g", "figure8", c, m, 1.0, mp, lp, 1.5, {"max_swing_deg": 10 * mp + lp}, seeds=2)
    for v in (1.0, 1.5):
        for k in (0.5, 1.0):
            grid += _rows("g", "figure8", "mcg", "uav", k, 0.24, 1.15, v, {"max_swing_deg": v + k}, seeds=2,
                          status=["ok", "diverged"])
    g = pd.DataFrame(grid)
    g.insert(0, "row", range(len(df), len(df) + len(g)))
    paths = plots.heatmaps(g, tmp_path) + plots.distributions(g, tmp_path)
    names = {p.name for p in paths}
    assert "heatmap_g_mass_length_max_swing_deg.png" in names
    assert "heatmap_g_speed_coupling_max_swing_deg.png" in names and "distribution_g.png" in names
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_tables_on_a_folder_without_rows_exits_2(tmp_path, capsys):
    assert cli.main(["tables", str(tmp_path), "--out", str(tmp_path / "t")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "dir:" in err[0]


def test_tuned_rows_get_their_own_table_rows_and_paired_held_out_metrics():
    """`tuned` rows (their own k_coup, 0.83) appear in Tables 7 and 8 and are paired with mcg at k_coup 1."""
    from mjx_quadarm.analysis.tuning import heldout_metrics

    rows = []
    rows += _rows("table7", "figure8", "pd", "none", 0.0, 0.24, 1.15, 1.5, {"max_swing_deg": 40.0})
    rows += _rows("table7", "figure8", "mcg", "coop", 1.0, 0.24, 1.15, 1.5, {"max_swing_deg": 20.0, "rms_error_m": 0.2})
    rows += _rows("table7", "figure8", "mcg", "coop", 0.5, 0.24, 1.15, 1.5, {"max_swing_deg": 99.0})
    rows += _rows("table7", "figure8", "tuned", "coop", 0.83, 0.24, 1.15, 1.5,
                  {"max_swing_deg": [15.0, 15.0, 15.0, 15.0], "rms_error_m": 0.1},
                  status=["ok", "ok", "ok", "diverged"])
    for mp in (0.10, 0.50):
        rows += _rows("table8", "square", "pd", "none", 0.0, mp, 1.15, 0.371, {"rms_error_m": 0.3})
        rows += _rows("table8", "square", "mcg", "coop", 1.0, mp, 1.15, 0.371, {"rms_error_m": 0.2})
        rows += _rows("table8", "square", "tuned", "coop", 0.83, mp, 1.15, 0.371, {"rms_error_m": 0.1})
    df = pd.DataFrame(rows)
    df.insert(0, "row", range(len(df)))
    tables = {t.number: t for t in build_tables(df)}
    c = _ours(tables[7], "Tuned MCG-FBL coop (ours)", "Max swing [deg]")
    assert c["mean"] == pytest.approx(15.0) and c["n_used"] == 3 and c["n_diverged"] == 1
    assert "Tuned RMS [m] (ours)" in tables[8].display.columns
    assert _ours(tables[8], "(0.50, 1.15)", "Tuned RMS [m]")["mean"] == pytest.approx(0.1)
    metrics, summary = heldout_metrics(df[df.experiment == "table7"])
    b, t, change, lower, n = summary["rms_error_m"]
    assert (b, t, n, lower) == (pytest.approx(0.2), pytest.approx(0.1), 3, 3) and change == pytest.approx(-50.0)
    assert summary["max_swing_deg"][1] == pytest.approx(15.0) and summary["new_divergences"] == 1
    assert set(metrics["controller"]) == {"pd", "mcg/coop (Table 4, k_coup 1)", "tuned/coop"}


def test_the_claims_of_two_sweep_folders_side_by_side():
    """``quadarm report DIR --compare OTHER``: one row per claim, and whether its verdict changed."""
    from mjx_quadarm.analysis.compare import comparison

    root = Path(__file__).resolve().parents[1] / "results"
    lines = comparison(root / "quick", root / "claims")
    assert lines[0].startswith("## The claims here against") and "(4 seeds)" in lines[2]
    rows = {ln.split(" | ")[0].lstrip("| "): ln for ln in lines if ln.startswith("| ") and "---" not in ln}
    assert rows["40–57 % peak-swing reduction vs pd"].endswith("| changed (partly → agrees) |")  # Table 6 only in claims
    assert rows["44–70 % settling-time reduction"].endswith("| not measured in both |")  # quick has no table9
    assert rows["22.8–28.8 % rms tracking-error reduction vs pd"].endswith("| same |")


def test_the_committed_paper_tables_rebuild_from_its_rows():
    """``mq.tables("results/paper")`` (and so ``quadarm tables``) gives the committed Tables 5-9."""
    import mjx_quadarm as mq

    root = Path(__file__).resolve().parents[1] / "results" / "paper"
    tables = mq.tables(root)
    assert [t.number for t in tables] == [5, 6, 7, 8, 9]
    for t in tables:
        assert t.markdown() + "\n" == (root / "tables" / f"table{t.number}.md").read_text(), t.number


def test_figure_labels_are_words_with_units():
    assert plots.variant("pd", "none") == "PD, no swing compensation"
    assert plots.variant("mcg", "uav", 1.0) == "MCG, platform channel, k_coup = 1"
    assert plots.variant("tuned", "coop") == "MCG, tuned gains, arm + platform (coop)"
    assert plots.scenario_words("accel_brake") == "accelerate-brake run"
    assert all(unit in label for (label, _), unit in zip(plots.METRICS.values(), ("[deg]", "[m]", "[s]")))
