"""The report's section "Every grade change", through the real commands.

On a copy of the toy store (tests/conftest.py: an A -> D dataset of the paper machine and the
small models trained on it): HOFLON and the PI on A -> D (the specialist), a report; then a
mixed dataset of four changes with one held out, models trained on it, rollouts of the four
changes of HOFLON, IQL, the PI and the oracle, and a report again. The section's cells are the
ratios of the rollouts' own per-change means, its held-out marks follow the rollouts' config,
it is in summary.json, report.md, report.html and the terminal, and without a rollout of
several changes the report is as it was.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pandas as pd
import pytest
from rich.console import Console

from hoflon_cli.cli import report_cmd
from hoflon_cli.plants import PAPER
from hoflon_cli.report.grades import GRADE_FIGURE, MAPS, grade_figure, map_cells
from hoflon_cli.store import ArtifactStore

CHANGES = "A-D,C-F,B-G,D-B"
RUN = ("--steps", "10", "--profile", "small")


def _made(cli, root: Path, *args: str) -> str:
    return cli.json_out(cli(root, *args, json=True))["artifact"]


@pytest.fixture(scope="module")
def study(toy_store: Path, tmp_path_factory: pytest.TempPathFactory, cli) -> dict:
    """The store, the report before and after the rollouts of every change, and their ids."""
    root = tmp_path_factory.mktemp("grades") / "store"
    shutil.copytree(toy_store, root, symlinks=True)
    ids = {}
    for policy in ("pi", "hoflon"):
        run = ("control", "--plant", "paper", "--policy", policy, "--episodes", "2", *RUN)
        ids[f"{policy}-a-d"] = _made(cli, root, *run)
    before = _made(cli, root, "report", "--plant", "paper")
    generate = ("generate-data", "--plant", "paper", "--transitions", CHANGES)
    dataset = _made(cli, root, *generate, "--runs-per-transition", "2", "--hold-out", "1")
    for kind in ("critic", "aae", "iql"):
        cli(root, f"train-{kind}", "--plant", "paper", "--profile", "small", "--dataset", dataset)
    for policy, episodes in (("hoflon", "2"), ("iql", "2"), ("pi", "2"), ("oracle", "1")):
        run = ("control", "--plant", "paper", "--transitions", CHANGES, "--policy", policy)
        ids[policy] = _made(cli, root, *run, "--episodes", episodes, *RUN)
    output = cli(root, "report", "--plant", "paper").output
    store = ArtifactStore(root)
    after = store.latest("report", PAPER.id)
    return {
        "store": store,
        "dataset": store.resolve(dataset),
        "before": store.resolve(before),
        "after": after,
        "ids": ids,
        "output": output,
    }


def _summary(report) -> dict:
    return json.loads(report.file("summary.json").read_text(encoding="utf-8"))


def _own_means(rollout) -> dict[str, float]:
    """Mean cumulative reward of each change's ok episodes, from the rollout's own file."""
    episodes = pd.read_parquet(rollout.file("episodes.parquet"))
    done = episodes[episodes["status"] == "ok"]
    return done.groupby("transition")["cumulative_reward"].mean().to_dict()


def test_the_cells_are_the_ratios_of_the_rollouts_own_means(study) -> None:
    store, ids = study["store"], study["ids"]
    section = _summary(study["after"])["grades"]
    assert {s: e["artifact"] for s, e in section["rollouts"].items()} == {
        s: ids[s] for s in ("hoflon", "iql", "pi", "oracle")
    }
    means = {s: _own_means(store.resolve(ids[s])) for s in ("hoflon", "iql", "oracle")}
    for strategy, own in means.items():  # the rollouts' manifests say the same
        stored = store.resolve(ids[strategy]).metrics["by_transition"]
        assert own == pytest.approx({t: stored[t]["mean"] for t in own})
    logged = store.resolve(ids["hoflon"]).extra["dataset_summary"]
    assert [c["transition"] for c in section["cells"]] == CHANGES.split(",")
    for cell in section["cells"]:
        label = cell["transition"]
        assert (cell["from"], cell["to"]) == tuple(label.split("-"))
        hoflon, iql, oracle = (means[s][label] for s in ("hoflon", "iql", "oracle"))
        assert cell["hoflon_vs_oracle"] == pytest.approx(hoflon / oracle, rel=1e-12)
        assert cell["iql_vs_oracle"] == pytest.approx(iql / oracle, rel=1e-12)
        best = (logged[label] or {}).get("best")
        if best is None:
            assert cell["hoflon_vs_best_logged"] is None
        else:
            expected = hoflon / best["cumulative_reward"]
            assert cell["hoflon_vs_best_logged"] == pytest.approx(expected, rel=1e-12)
    assert section["rollouts"]["oracle"]["episodes_per_change"] == 1
    assert section["rollouts"]["hoflon"]["episodes_per_change"] == 2
    # A -> D beside the specialist: the ordinary HOFLON rollout, models of the A -> D dataset
    entry = section["default_change"]
    assert entry["specialist"] == ids["hoflon-a-d"]
    rows = {row["key"]: row for row in entry["rows"]}
    specialist = pd.read_parquet(store.resolve(ids["hoflon-a-d"]).file("episodes.parquet"))
    mean = float(specialist.loc[specialist["status"] == "ok", "cumulative_reward"].mean())
    assert rows["specialist"]["mean"] == pytest.approx(mean, rel=1e-12)
    expected = means["hoflon"]["A-D"] / mean
    assert rows["hoflon"]["vs_specialist"] == pytest.approx(expected, rel=1e-12)


def test_held_out_changes_are_marked_as_the_rollouts_config_says(study) -> None:
    store, ids = study["store"], study["ids"]
    section = _summary(study["after"])["grades"]
    held_out = store.resolve(ids["hoflon"]).config["held_out"]
    assert held_out == study["dataset"].config["held_out"] and len(held_out) == 1
    assert [c["transition"] for c in section["cells"] if c["held_out"]] == held_out
    assert section["held_out"] == held_out and section["unseen"] == held_out
    # the table's held-out row holds that change alone; it has no logged run to beat
    rows = {row["group"]: row for row in section["table"]}
    assert rows["held_out"]["n_changes"] == 1 and rows["seen"]["n_changes"] == 3
    assert rows["held_out"]["hoflon_beats_best_logged"] is None
    assert rows["seen"]["hoflon_beats_best_logged"]["of"] == 3
    # the marks: a † in the table form of each map and on the figure, where held out only
    start, target = held_out[0].split("-")
    names = section["grades"]
    _, cells = map_cells(section, "hoflon_vs_oracle")
    marked = [(row[0], names[j]) for row in cells for j, c in enumerate(row[1:]) if "†" in c]
    assert marked == [(start, target)]
    figure = grade_figure(section)
    for ax in figure.axes[: len(MAPS)]:
        daggers = [t.get_position() for t in ax.texts if "†" in t.get_text()]
        assert daggers == [(names.index(target), names.index(start))]
        outlines = [p for p in ax.patches if not p.get_fill() and p.get_linewidth() >= 2.0]
        assert len(outlines) == 1
        assert outlines[0].get_xy() == pytest.approx(
            (names.index(target) - 0.47, names.index(start) - 0.47)
        )


def test_the_section_is_in_every_output_of_the_report(study) -> None:
    after, ids = study["after"], study["ids"]
    summary = _summary(after)
    assert "grades" in summary and not any("grade change" in w for w in summary["warnings"])
    markdown = after.file("report.md").read_text(encoding="utf-8")
    assert "## Every grade change" in markdown and f"]({GRADE_FIGURE})" in markdown
    assert "HOFLON > best logged" in markdown and "A → D specialist" in markdown
    assert after.file(GRADE_FIGURE).read_bytes()[:4] == b"\x89PNG"
    assert GRADE_FIGURE in after.extra["figures"]
    html = after.file("report.html").read_text(encoding="utf-8")
    assert html.count("data:image/png;base64,") == len(summary["figures"]) + 1
    assert {ids[s] for s in ("hoflon", "iql", "pi", "oracle")} <= set(after.parents)
    output = study["output"]
    assert "every grade change" in output and "A → D: every change beside" in output
    assert "HOFLON ÷ oracle († held out" in output


def _without_section(markdown: str, extra_ids: list[str]) -> str:
    """The report's Markdown without the grade-change section and the provenance rows of the
    artifacts only the section reads."""
    markdown = re.sub(r"## Every grade change\n.*?(?=\n## )", "", markdown, flags=re.S)
    lines = [line for line in markdown.splitlines() if not any(i in line for i in extra_ids)]
    return "\n".join(lines).replace("\n\n\n", "\n\n")


def test_without_a_rollout_of_every_change_the_report_is_as_before(study) -> None:
    before, after, ids = study["before"], study["after"], study["ids"]
    summary = _summary(before)
    assert "grades" not in summary
    assert GRADE_FIGURE not in before.files and GRADE_FIGURE not in before.extra["figures"]
    markdown = before.file("report.md").read_text(encoding="utf-8")
    assert "Every grade change" not in markdown
    # the section adds itself and its rollouts; everything else reads as before
    mixed = [ids[s] for s in ("hoflon", "iql", "pi", "oracle")]
    assert _without_section(after.file("report.md").read_text(encoding="utf-8"), mixed) == (
        _without_section(markdown, mixed)
    )
    again = _summary(after)
    del again["grades"]
    again["provenance"]["artifacts"] = [
        a for a in again["provenance"]["artifacts"] if a["id"] not in mixed
    ]
    assert again == summary
    assert after.metrics == before.metrics


def test_the_terminal_section_fits_100_columns(study, monkeypatch) -> None:
    section = json.loads(json.dumps(_summary(study["after"])["grades"]))
    for cell in section["cells"]:  # the widest values a full-scale store shows
        for stats in cell["reward"].values():
            stats.update(mean=-1730.4, median=-1730.4)
    for row in section["table"]:
        row["n_changes"] = 42
        row["mean"] = dict.fromkeys(row["mean"], -1730.4)
        row.update(hoflon_vs_oracle=-123.45, iql_vs_oracle=-123.45)
        for key in ("hoflon_beats_iql", "hoflon_beats_best_logged", "hoflon_beats_pi_median"):
            row[key] = {"wins": 42, "of": 42}
    for row in section["default_change"]["rows"]:
        row.update(artifact="paper-machine/rollout/v1234", dataset="paper-machine/dataset/v123")
        row.update(n_episodes=100, mean=-1730.4, vs_specialist=-12.34, vs_oracle=-12.34)
    console = Console(width=100, record=True)
    monkeypatch.setattr(report_cmd, "console", console)
    report_cmd._render_grades(section)
    text = console.export_text()
    assert "…" not in text, text
    assert max(len(line.rstrip()) for line in text.splitlines()) <= 100, text
    assert "42 / 42" in text and "-1730.4" in text and "rollout/v1234" in text


def test_rollouts_on_other_episodes_are_warned_of_and_matching_ones_preferred(study, cli) -> None:
    """Last: it adds rollouts to the module's store (the reports above are already made)."""
    store, ids = study["store"], study["ids"]
    root = store.root
    run = ("control", "--plant", "paper", "--transitions", CHANGES, "--episodes", "1", *RUN)
    newest = _made(cli, root, *run, "--policy", "hoflon", "--seed", "1")
    summary = cli.json_out(cli(root, "report", "--plant", "paper", json=True))
    assert summary["grades"]["rollouts"]["hoflon"]["artifact"] == newest
    warned = [w for w in summary["warnings"] if w.startswith("every grade change:")]
    assert len(warned) == 3 and all("seed 0 (HOFLON 1)" in w for w in warned)
    assert {ids[s] for s in ("iql", "pi", "oracle")} == {w.split()[3] for w in warned}
    iql = _made(cli, root, *run, "--policy", "iql", "--seed", "1")
    _made(cli, root, *run, "--policy", "iql", "--seed", "2")  # newer, on other episodes
    summary = cli.json_out(cli(root, "report", "--plant", "paper", json=True))
    chosen = {s: e["artifact"] for s, e in summary["grades"]["rollouts"].items()}
    assert chosen == {"hoflon": newest, "iql": iql, "pi": ids["pi"], "oracle": ids["oracle"]}
    warned = [w for w in summary["warnings"] if w.startswith("every grade change:")]
    assert {w.split()[3] for w in warned} == {ids["pi"], ids["oracle"]}
