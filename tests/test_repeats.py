"""Repeats and batch invariance: a config's trajectory is bitwise the same alone and in
any batch (learned source), the repeats' perturbations are seeded and as specified, and
table cells are medians and ranges over the repeats."""

from __future__ import annotations

import math

import numpy as np
import pytest

from jaxloc.data import open_sequence
from jaxloc.evaluate import repeat_options, table_one, table_two

from eval_scene import H, W, N, write_scene


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("repeats") / "turn_rain")


def test_member_of_a_batch_equals_the_config_alone(scene):
    # The learned source, where a vmapped batch had moved one config's ATE by ±15 %.
    from jaxloc import slam
    from jaxloc.slam import open_for_method, resolve_route

    # flows here are 4–12 px at the 640-px reference width, so thresholds of 6–9 px
    base = [f"height={H}", f"width={W}", "chunk=8", "frontend.buffer_size=5"]
    cfgs = [
        slam.load_method_config("configs/mds.yaml", base + ["heuristics.fixed_threshold=9.0"]),
        slam.load_method_config("configs/mds_cgrp_h.yaml", base + ["heuristics.threshold_low=6.0", "heuristics.threshold_high=9.0"]),
    ]
    seq = open_for_method(scene, cfgs[0], max_frames=12)
    route = resolve_route(seq, cfgs[1]).route
    batch = slam.run_batch(seq, cfgs, route)
    assert not np.array_equal(batch[0].outputs["threshold"], batch[1].outputs["threshold"])  # the members differ
    alone = slam.run_sequence(seq, cfgs[1], route)  # the second member: after another config has run
    for k in ("T_world_cam", "is_keyframe", "confidence", "threshold", "used_grp"):
        np.testing.assert_array_equal(batch[1].outputs[k], alone.outputs[k], err_msg=k)


def test_repeat_perturbations(scene):
    assert repeat_options(0) == {}
    opts = repeat_options(2, noise_dn=1.5)
    assert opts == {"start": 2, "noise_sigma": 1.5 / 255, "noise_seed": 2}
    clean = open_sequence(scene)
    rep = open_sequence(scene, **opts)
    again = open_sequence(scene, **opts)
    assert len(rep) == N - 2 and rep.indices[0] == 2
    np.testing.assert_allclose(rep.poses[0], np.eye(4), atol=1e-12)  # GT rebased to the new first frame
    np.testing.assert_allclose(rep.poses[3], np.linalg.inv(clean.poses[2]) @ clean.poses[5], atol=1e-9)
    a, b = rep.frame(3), again.frame(3)
    np.testing.assert_array_equal(a[0], b[0])  # seeded per raw frame: the same however read
    chunk = rep.read_chunk(0, 5)
    np.testing.assert_array_equal(chunk.left[3], a[0])
    d = np.concatenate([(a[c] - clean.frame(5)[c]).ravel() for c in (0, 1)])
    inside = np.concatenate([((clean.frame(5)[c] > 0.02) & (clean.frame(5)[c] < 0.98)).ravel() for c in (0, 1)])
    assert abs(d[inside].std() - 1.5 / 255) < 0.1 * 1.5 / 255 and abs(d[inside].mean()) < 2e-4
    other = open_sequence(scene, **repeat_options(3, noise_dn=1.5))
    assert not np.array_equal(other.frame(2)[0], a[0])  # same raw frame 5, another seed


# the routed suite with the shipped weights: every repeat run so far
ROUTED_REPEATS_CSV = "synthetic_routed_real_ms_repeats5.csv"


def _r(seq, method, ate, rep, thr=None, failed=False, rain=True, blur=0.3):
    return {"sequence": seq, "method": method, "threshold": thr, "repeat": rep, "ate_m": ate, "blur_index": blur,
            "rain": rain, "tracking_failed": failed, "tracked_length_m": 10.0}  # fmt: skip


def test_tables_show_medians_and_ranges():
    mds_a, best_a = [2.0, 2.4, 1.9, 2.2, 2.1], [1.0, 1.2, 0.9, 1.1, 1.05]
    mds_b, best_b = [3.0, 3.5, 2.8, 3.1, 3.3], [3.2, 2.9, 3.6, 3.0, 3.4]
    rows = []
    for k in range(5):
        rows += [_r("a", "MDS", mds_a[k], k, 2.4), _r("a", "MDS", 9.0, k, 1.2), _r("a", "MDS+CGRP+H", best_a[k], k),
                 _r("b", "MDS", mds_b[k], k, 2.4), _r("b", "MDS", 9.0, k, 1.2), _r("b", "MDS+CGRP+H", best_b[k], k, blur=0.5),
                 _r("a", "ORB-VO", 5.0 + k, k, failed=k < 3)]  # fmt: skip
    t1 = table_one(rows).splitlines()
    mds = next(line for line in t1 if line.startswith("| MDS |"))
    cells = [c.strip() for c in mds.strip("|").split("|")]
    assert cells[1] == f"{np.median(mds_a):.2f} [{min(mds_a):.2f}–{max(mds_a):.2f}]"
    avg = [(x + y) / 2 for x, y in zip(mds_a, mds_b)]  # per repeat, the mean over the sequences
    assert cells[3] == f"{np.median(avg):.2f} [{min(avg):.2f}–{max(avg):.2f}]"
    orb = next(line for line in t1 if line.startswith("| ORB-VO |"))
    assert "| - (3/5 lost) |" in orb  # most repeats lost the track: no median
    imp = [c.strip() for c in t1[-1].strip("|").split("|")]
    ia = 100 * (np.median(mds_a) - np.median(best_a)) / np.median(mds_a)
    ib = 100 * (np.median(mds_b) - np.median(best_b)) / np.median(mds_b)
    assert imp[1] == f"{ia:.1f} (beyond)"  # ranges 1.9–2.4 and 0.9–1.2 do not overlap
    assert imp[2] == f"{ib:.1f} (within)"  # 2.8–3.5 and 2.9–3.6 do
    t2 = table_two(rows).splitlines()
    assert t2[0] == "| Sequence | Blur index | MDS 1.2 | MDS 2.4 | MDS+CGRP+H |"
    row_a = [c.strip() for c in next(line for line in t2 if line.startswith("| a |")).strip("|").split("|")]
    assert row_a[3] == f"{np.median(mds_a):.2f} [{min(mds_a):.2f}–{max(mds_a):.2f}]"
    assert math.isclose(float(row_a[2].split()[0]), 9.0)


def test_readme_real_image_medians_come_from_the_committed_runs():
    """The medians-of-5 tables on kitti_clip (README, docs/results.md) are table_one of the committed rows."""
    import pathlib

    from jaxloc.evaluate import read_results_csv

    root = pathlib.Path(__file__).resolve().parents[1]
    rows = read_results_csv(root / "docs" / "results" / "kitti_clip_repeats5.csv")
    assert sorted({r["repeat"] for r in rows}) == [0, 1, 2, 3, 4] and len(rows) == 60
    t1 = {line.split("|")[1].strip(): [c.strip() for c in line.strip("|").split("|")[1:]] for line in table_one(rows).splitlines()[2:]}
    readme = (root / "README.md").read_text() + (root / "docs" / "results.md").read_text()
    for method, label in (("ORB-VO", "ORB-VO"), ("MDS (classical)", "MDS, classical, 192×640")):
        clear, heavy, night = t1[method][:3]
        assert f"| {clear} | {heavy} | {night.replace('(1/5 lost)', '(1 of 5 lost)')} |" in readme, (method, clear, heavy, night)
        ates = sorted(r["ate_m"] for r in rows if r["method"] == method and r["sequence"] == "kitti_clip")
        assert clear == f"{np.median(ates):.3f} [{ates[0]:.3f}–{ates[-1]:.3f}]"


def test_readme_learned_rows_at_both_resolutions_come_from_the_committed_runs():
    """README's kitti_clip rows of the shipped configs (192×640 with the reweighting), of
    the defaults before (96×320) and of 192×640 without the reweighting, and
    docs/results.md's `robust_px` rows, are table_one's cells of the committed rows."""
    import pathlib

    from jaxloc.evaluate import read_results_csv

    root = pathlib.Path(__file__).resolve().parents[1]
    readme = (root / "README.md").read_text()
    for csv_name, method, label in (
        ("kitti_clip_default_real_ms_repeats5.csv", "MDS", "MDS, learned, 96×320"),
        ("kitti_clip_default_real_ms_repeats5.csv", "MDS+RP", "MDS+RP, learned, 96×320, before the turn allowance"),
        (
            "kitti_clip_route_prior_turn_allowance_repeats5.csv",
            "MDS+RP",
            "MDS+RP, learned, 96×320, the route as drawn (with the turn allowance; rows: `docs/results/kitti_clip_route_prior_turn_allowance_repeats5.csv`)",
        ),
        (
            "kitti_clip_route_prior_zigzag_repeats5.csv",
            "MDS+RP",
            "MDS+RP, learned, 96×320, the route de-zig-zagged (rows: `docs/results/kitti_clip_route_prior_zigzag_repeats5.csv`)",
        ),
        ("kitti_clip_real_ms_192x640_repeats5.csv", "MDS", "MDS, learned, 192×640 without the reweighting (`--set frontend.robust_px=0`)"),
        ("kitti_clip_default_192_repeats5.csv", "MDS", "**MDS, learned, the default (`configs/mds.yaml`: 192×640, residual reweighting)**"),
        ("kitti_clip_default_192_repeats5.csv", "MDS+RP", "MDS+RP, learned, the default (`configs/mds_rp.yaml`: 192×640, no reweighting)"),
        (
            "kitti_clip_rp_robust01_repeats5.csv",
            "MDS+RP",
            "MDS+RP, learned, 192×640 with the reweighting (`--set frontend.robust_px=0.1`; rows: `docs/results/kitti_clip_rp_robust01_repeats5.csv`)",
        ),
        ("kitti_clip_default_192_repeats5.csv", "MDS+CGRP+H", "MDS+CGRP+H, learned, the default (`configs/mds_cgrp_h.yaml`)"),
    ):
        rows = [r for r in read_results_csv(root / "docs" / "results" / csv_name) if r["sequence"] != "kitti_stalled"]
        assert {r["repeat"] for r in rows} == {0, 1, 2, 3, 4}
        t1 = {line.split("|")[1].strip(): [c.strip() for c in line.strip("|").split("|")[1:]] for line in table_one(rows).splitlines()[2:]}
        cells = t1[method][:3]
        if label.endswith("**"):  # a bold label: bold cells
            cells = [f"**{c}**" for c in cells]
        assert f"| {label} | {' | '.join(cells)} |" in readme, (label, cells)
    doc = (root / "docs" / "results.md").read_text()
    for v in ("0.3", "1.0"):
        rows = read_results_csv(root / "docs" / "results" / f"kitti_clip_robust_px{v}_repeats5.csv")
        assert {r["repeat"] for r in rows} == {0, 1, 2, 3, 4} and len(rows) == 15
        mds = next(line for line in table_one(rows).splitlines() if line.startswith("| MDS |"))
        cells = [c.strip() for c in mds.strip("|").split("|")[1:4]]
        assert f"| `frontend.robust_px={v}` | {' | '.join(cells)} |" in doc, (v, cells)


def test_route_prior_tables_come_from_the_committed_runs():
    """docs/results.md's route-prior tables: the suite's is table_one of the committed
    single runs, the KITTI one the medians [min–max] of the committed repeats."""
    import pathlib

    from jaxloc.evaluate import read_results_csv

    root = pathlib.Path(__file__).resolve().parents[1]
    doc = (root / "docs" / "results.md").read_text()
    suite = read_results_csv(root / "docs" / "results" / "synthetic_route_prior.csv")
    for line in table_one(suite, best="MDS+RP").splitlines()[3:]:  # the methods and the improvement row
        assert line in doc, line
    kitti = read_results_csv(root / "docs" / "results" / "kitti_clip_route_prior_repeats5.csv")
    cells = []
    for seq in ("kitti_clip", "kitti_heavy_rain", "kitti_night_rain"):
        a = sorted(r["ate_m"] for r in kitti if r["method"] == "MDS+RP" and r["sequence"] == seq)
        assert len(a) == 5
        d = 3 if np.median(a) < 1 else 2  # the tables' 3 significant digits
        cells.append(f"{np.median(a):.{d}f} [{a[0]:.{d}f}–{a[-1]:.{d}f}]")
    assert f"| MDS+RP | {' | '.join(cells)} |" in doc, cells


def test_paper_setup_suite_table_comes_from_the_committed_runs():
    """The paper-setup Table I (README and docs/results.md) is table_one of the committed
    rows; the README labels it as single runs and quotes its rain averages' range."""
    import pathlib

    from jaxloc.evaluate import read_results_csv

    root = pathlib.Path(__file__).resolve().parents[1]
    rows = read_results_csv(root / "docs" / "results" / "synthetic_paper_init.csv")
    assert len(rows) == 20 and len({r["sequence"] for r in rows}) == 5
    text = (root / "docs" / "results.md").read_text()
    lines = table_one(rows).splitlines()
    for line in lines:
        assert line in text, line
    readme = (root / "README.md").read_text()
    for line in lines:
        assert "  " + line in readme, line
    assert "Table I of the suite with the four paper configs, one\n  run each" in readme
    rain_avg = sorted(float(line.split(" | ")[-2]) for line in lines if line.startswith("| MDS"))
    assert f"rain averages {rain_avg[0]:.0f}–{rain_avg[-1]:.0f} m" in readme


def test_routed_suite_table_comes_from_the_committed_runs():
    """Table I on the routed suite (README and docs/results.md) is table_one of the
    committed rows, with both improvement rows (the paper's method and the route prior)."""
    import pathlib

    from jaxloc.evaluate import read_results_csv

    root = pathlib.Path(__file__).resolve().parents[1]
    rows = read_results_csv(root / "docs" / "results" / "synthetic_routed.csv")
    assert len(rows) == 15 and len({r["sequence"] for r in rows}) == 5
    assert all(r["sequence_path"].rsplit("/", 1)[-1].startswith(r["sequence"] + "-") for r in rows)
    # MDS reads no route: the same scores as on the centreline suite
    centreline = read_results_csv(root / "docs" / "results" / "synthetic_route_prior.csv")
    mds = lambda rs: {r["sequence"]: r["ate_m"] for r in rs if r["method"] == "MDS"}  # noqa: E731
    assert mds(rows) == mds(centreline) and len(mds(rows)) == 5
    lines = table_one(rows).splitlines() + table_one(rows, best="MDS+RP+H").splitlines()[-1:]
    text = (root / "docs" / "results.md").read_text()  # the single runs with the rendered-city weights
    for line in lines:
        assert line in text, line


def test_routed_suite_medians_come_from_the_committed_runs():
    """The routed suite's Table I with the shipped weights (README and docs/results.md):
    medians and ranges over every committed repeat of the three methods, both
    improvement rows."""
    import pathlib

    from jaxloc.evaluate import read_results_csv

    root = pathlib.Path(__file__).resolve().parents[1]
    rows = read_results_csv(root / "docs" / "results" / ROUTED_REPEATS_CSV)
    k = len({r["repeat"] for r in rows})
    assert len(rows) == 3 * 5 * k and len({r["sequence"] for r in rows}) == 5
    lines = table_one(rows).splitlines() + table_one(rows, best="MDS+RP+H").splitlines()[-1:]
    text = (root / "docs" / "results.md").read_text()  # the table before the rest hold
    assert f"medians of {k}" in text
    for line in lines:
        assert line in text, line


def test_rest_hold_table_comes_from_the_committed_runs():
    """The routed suite's Table I with the rest hold (docs/results.md; README keeps its
    MDS, MDS+CGRP+H and MDS+hold rows): MDS and MDS+CGRP+H from the routed suite's
    repeats, MDS+RP+H (with the hold, before the turn allowance) and MDS+hold from their
    own five repeats, both improvement rows; and the configs that made them are the
    shipped files."""
    import pathlib

    from jaxloc.evaluate import read_results_csv
    from jaxloc.slam import load_method_config

    root = pathlib.Path(__file__).resolve().parents[1]
    new = read_results_csv(root / "docs" / "results" / "synthetic_routed_rest_hold_repeats5.csv")
    assert len(new) == 2 * 5 * 5 and {r["repeat"] for r in new} == set(range(5))
    assert {(r["method"], r["config"]) for r in new} == {("MDS+RP+H", "configs/mds_rp_h.yaml"), ("MDS+hold", "configs/mds_hold.yaml")}
    assert load_method_config(root / "configs" / "mds_rp_h.yaml").heuristics.use_rest_hold
    assert load_method_config(root / "configs" / "mds_hold.yaml").heuristics.use_rest_hold
    old = read_results_csv(root / "docs" / "results" / ROUTED_REPEATS_CSV)
    rows = [r for r in old if r["method"] in ("MDS", "MDS+CGRP+H")] + new
    lines = table_one(rows, best="MDS+RP+H").splitlines() + table_one(rows, best="MDS+hold").splitlines()[-1:]
    text = (root / "docs" / "results.md").read_text()
    for line in lines:
        assert line in text, line
    readme = (root / "README.md").read_text()
    for line in lines:
        if line.startswith(("| MDS |", "| MDS+CGRP+H |", "| MDS+hold |", "| improvement MDS+hold")):
            assert line in readme, line
    improvement = lines[-2]
    assert "| 28.5 (beyond) | 28.2 (beyond) |" in improvement
    mds_rp_h = next(line for line in lines if line.startswith("| MDS+RP+H |"))
    assert "| MDS+RP+H before the turn allowance |" + mds_rp_h[len("| MDS+RP+H |"):] in readme


def test_turn_allowance_table_comes_from_the_committed_runs():
    """The routed suite's Table I with the turn allowance (README and docs/results.md):
    MDS from the routed suite's repeats, MDS+RP+H from its own five repeats with the
    shipped config, and the improvement row whose figures the README quotes."""
    import pathlib

    from jaxloc.evaluate import read_results_csv

    root = pathlib.Path(__file__).resolve().parents[1]
    rows = read_results_csv(root / "docs" / "results" / "synthetic_routed_turn_allowance_repeats5.csv")
    new = [r for r in rows if r["method"] == "MDS+RP+H"]
    assert len(new) == 5 * 5 and {r["repeat"] for r in new} == set(range(5)) and {r["config"] for r in new} == {"configs/mds_rp_h.yaml"}
    old = read_results_csv(root / "docs" / "results" / ROUTED_REPEATS_CSV)
    mds = [r for r in old if r["method"] == "MDS"]
    key = lambda r: (r["sequence"], r["repeat"])  # noqa: E731
    assert sorted((key(r), r["ate_m"]) for r in rows if r["method"] == "MDS") == sorted((key(r), r["ate_m"]) for r in mds)
    lines = table_one(mds + new, best="MDS+RP+H").splitlines()[3:]
    for doc in ("README.md", "docs/results.md"):
        text = (root / doc).read_text()
        for line in lines:
            assert line in text, (doc, line)
    assert "| 35.4 (beyond) | 28.6 (beyond) |" in lines[-1]
    readme = (root / "README.md").read_text()
    assert "35.4 % lower (1.89 → 1.22 m)" in readme and "28.6 % lower (1.61 → 1.15 m)" in readme


README_SUITE_FIGURES = ("15.7 [8.9–35.8] m", "5.18 [4.12–9.58] m", "2.65 [2.21–2.71]", "2.75 [2.33–3.08] m", "2.9× MDS's (5.59 against 1.90 m)")
SUITE_REPEAT_CSVS = tuple(f"synthetic_rain_real_ms_repeat{k}.csv" for k in range(5))


def test_benchmark_suite_tables_with_the_shipped_weights_come_from_the_committed_runs():
    """Tables I and II of the benchmark suite with the shipped weights (docs/results.md)
    are table_one and table_two of the committed repeats: every (drive, method,
    threshold) run once per repeat, the MDS runs those of the routed suite (MDS reads no
    route), and the README's figures the table's cells."""
    import pathlib
    import sys

    from jaxloc.evaluate import read_results_csv

    root = pathlib.Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root / "eval"))
    import merge_results

    # the docs' command: refuses a run twice and drives or methods with other repeats
    rows = merge_results.merge([root / "docs" / "results" / name for name in SUITE_REPEAT_CSVS])
    for r in rows:
        r["repeat"] = r.get("repeat") or 0  # a --repeats 1 evaluation writes no index: repeat 0
    assert len(rows) == len(SUITE_REPEAT_CSVS) * 5 * 11
    assert {r["repeat"] for r in rows} == set(range(len(SUITE_REPEAT_CSVS)))
    routed = read_results_csv(root / "docs" / "results" / ROUTED_REPEATS_CSV)
    mds = {(r["sequence"], r["repeat"]): r for r in rows if r["method"] == "MDS" and r["threshold"] == 2.4}
    there = {(r["sequence"], r["repeat"]): r for r in routed if r["method"] == "MDS"}
    assert len(mds) == 5 * len(SUITE_REPEAT_CSVS)
    same_keyframes = 0
    for key, r in mds.items():  # the same runs on other machines: float rounding moves the ATE, the keyframes hardly
        assert abs(r["keyframes"] - there[key]["keyframes"]) <= 1, key
        same_keyframes += r["keyframes"] == there[key]["keyframes"]
        assert abs(r["ate_m"] - there[key]["ate_m"]) < 0.14 * there[key]["ate_m"], key  # docs/results.md: up to 13 %
    text = (root / "docs" / "results.md").read_text()
    readme = (root / "README.md").read_text()
    assert "the median of repeats 0–4" in text and "medians of 5" in readme
    assert f"{same_keyframes} of the {len(mds)} pairs keep identical keyframe counts" in text
    for line in table_one(rows).splitlines() + table_two(rows).splitlines():
        assert line in text, line
        assert line in readme, line
    for figure in README_SUITE_FIGURES:
        assert figure in readme, figure


def test_first_repeat_plans_the_full_evaluations_later_repeats_and_merges(scene, tmp_path, capsys):
    """`first_repeat` J plans repeats J..K-1 with the perturbations and row indices of the
    full K-run plan; eval/merge_results.py joins such rows with the earlier repeats'
    into medians over all of them, and refuses duplicates and uneven repeat sets."""
    import pathlib
    import sys

    from jaxloc.errors import JaxlocError
    from jaxloc.evaluate import load_methods, plan_eval, write_results_csv

    methods = load_methods(["orb-vo"], thresholds=[2.4])
    full = plan_eval([str(scene)], methods, str(tmp_path / "a"), repeats=5)
    late = plan_eval([str(scene)], methods, str(tmp_path / "b"), repeats=5, first_repeat=3)
    assert [t.repeat for t in full] == [0, 1, 2, 3, 4] and [t.repeat for t in late] == [3, 4]
    assert [t.open_options for t in late] == [t.open_options for t in full[3:]]
    for bad in (-1, 5):
        with pytest.raises(JaxlocError, match="--first-repeat"):
            plan_eval([str(scene)], methods, str(tmp_path / "c"), repeats=5, first_repeat=bad)

    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "eval"))
    import merge_results

    ates = {"MDS": [2.0, 2.4, 1.9, 2.2, 2.1], "MDS+RP+H": [1.0, 1.2, 0.9, 1.1, 1.05]}
    rows = [_r("rain", m, a[k], k, thr=2.4 if m == "MDS" else None) for m, a in ates.items() for k in range(5)]
    early, later = tmp_path / "early.csv", tmp_path / "later.csv"
    write_results_csv(early, [r for r in rows if r["repeat"] < 3])
    write_results_csv(later, [r for r in rows if r["repeat"] >= 3])
    assert merge_results.main([str(early), str(later), "--out", str(tmp_path / "m")]) == 0
    table = (tmp_path / "m" / "table.md").read_text()
    assert "| MDS | 2.10 [1.90–2.40] |" in table and "| MDS+RP+H | 1.05 [0.900–1.20] |" in table
    assert "median over 5 repeats" in table
    assert merge_results.main([str(early), str(early), "--out", str(tmp_path / "n")]) == 2
    assert "is also in" in capsys.readouterr().err
    write_results_csv(later, [r for r in rows if r["repeat"] == 3 or (r["repeat"] == 4 and r["method"] == "MDS")])
    assert merge_results.main([str(early), str(later), "--out", str(tmp_path / "n")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("jaxloc: error: ") and "MDS+RP+H on rain has repeats [0, 1, 2, 3]" in err


def test_grp_h_with_the_rest_hold_figures_come_from_the_committed_runs():
    """The README's and docs' figure for MDS+GRP+H with the rest hold on the straight rain
    drive is the median [min–max] of its five committed repeats, made by the committed
    config (the paper's MDS+GRP+H plus the hold)."""
    import pathlib

    from jaxloc.evaluate import read_results_csv
    from jaxloc.slam import load_method_config

    root = pathlib.Path(__file__).resolve().parents[1]
    rows = read_results_csv(root / "docs" / "results" / "synthetic_rain_grp_h_hold_repeats5.csv")
    assert sorted(r["repeat"] for r in rows) == list(range(5)) and {r["sequence"] for r in rows} == {"rain"}
    cfg = load_method_config(root / rows[0]["config"])
    base = load_method_config(root / "configs" / "mds_grp_h.yaml")
    assert cfg.heuristics.use_rest_hold and not base.heuristics.use_rest_hold
    assert cfg.grp == base.grp and cfg.frontend == base.frontend
    a = sorted(r["ate_m"] for r in rows)
    figure = f"{np.median(a):.3f} [{a[0]:.3f}–{a[-1]:.3f}] m"
    for doc in ("README.md", "docs/results.md"):
        assert figure in (root / doc).read_text(), (doc, figure)


def test_the_default_rows_are_the_config_files_and_the_suite_row_their_runs():
    """The default's KITTI rows ran the config files as they are (no `--set`), at the
    192×640 they give KITTI's frames; its suite rows ran `configs/mds.yaml` at the
    drives' own 96×320, and the README's suite figures are table_one's cells of them."""
    import pathlib

    from jaxloc.evaluate import read_results_csv

    root = pathlib.Path(__file__).resolve().parents[1]
    kitti = read_results_csv(root / "docs" / "results" / "kitti_clip_default_192_repeats5.csv")
    assert {r["config"] for r in kitti} == {"configs/mds.yaml", "configs/mds_rp.yaml", "configs/mds_cgrp_h.yaml"}
    assert len(kitti) == 3 * 3 * 5
    suite = read_results_csv(root / "docs" / "results" / "synthetic_rain_default_repeats5.csv")
    assert {r["config"] for r in suite} == {"configs/mds.yaml"} and len(suite) == 5 * 5
    row = next(line for line in table_one(suite).splitlines() if line.startswith("| MDS |"))
    cells = [c.strip() for c in row.strip("|").split("|")[1:]]
    readme = (root / "README.md").read_text()
    assert f"| MDS, the default now (residual reweighting) | {' | '.join(cells)} |" in readme, cells
