"""The terminal report fits a 100-column terminal: no value is cut, nothing wraps."""

from __future__ import annotations

from rich.console import Console

from hoflon_cli.cli import report_cmd
from hoflon_cli.evaluate.metrics import MOVES, REWARD
from hoflon_cli.plants import PAPER, POLY
from hoflon_cli.report.result_robustness import result_cells
from hoflon_cli.report.tables import FRACTION_OF_ORACLE, STRATEGY_LABELS, comparison_cells


def _stats(mean: float, std: float) -> dict[str, float]:
    return {"mean": mean, "std": std, "min": mean - std, "max": mean + std}


def _rows(spec, reward: tuple[float, float]) -> list[dict]:
    """The widest rows a report shows: every strategy, negative and five-digit rewards."""
    rows = []
    for i, strategy in enumerate(("historical", "iql", "hoflon", "pi", "oracle")):
        metrics = {f"rmse_{e}": _stats(0.1234 + i, 0.0123) for e in spec.errors}
        metrics[MOVES] = _stats(13.91, 2.05)
        metrics[REWARD] = _stats(reward[0] * (-1) ** i, reward[1])
        rows.append(
            {
                "label": STRATEGY_LABELS[strategy],
                "n_episodes": 100,
                "metrics": metrics,
                "reward_ratio_to_best_historical": -1.234,
                FRACTION_OF_ORACLE: -0.805,
            }
        )
    return rows


def test_the_comparison_table_fits_100_columns() -> None:
    for plant, reward in ((POLY, (-13383.7, 1891.3)), (PAPER, (-1730.4, 575.1))):
        spec = plant.spec
        best = {"run_id": 23, "metrics": {c: 0.1234 for c in (MOVES, REWARD)}}
        best["metrics"].update({f"rmse_{e}": 0.1111 for e in spec.errors})
        best[FRACTION_OF_ORACLE] = 0.4
        headers, cells = comparison_cells(spec, _rows(spec, reward), best, 3)
        console = Console(width=100, record=True)
        console.print(report_cmd._table(f"{spec.id}: mean ± std over 100 episodes", headers, cells))
        text = console.export_text()
        assert "…" not in text, text
        assert max(len(line.rstrip()) for line in text.splitlines()) <= 100, text
        assert "Oracle*" in text and "Best hist. (run 23)" in text


def test_the_robustness_of_the_result_fits_100_columns() -> None:
    strategies = ("historical", "iql", "hoflon", "pi", "oracle", "oracle-unconstrained")
    lowest = {"run_id": 100, REWARD: -13383.7}
    row = {"n_episodes": 100, "n_non_finite": 100, "mean": -13383.7, "median": -13383.7}
    row.update(lowest=lowest, highest=lowest, failed="100 / 100")
    rows = [{"label": STRATEGY_LABELS[strategy], **row} for strategy in strategies]
    headers, cells = result_cells({"threshold": {"value": 6000.0}, "rows": rows})
    console = Console(width=100, record=True)
    console.print(report_cmd._table("robustness of the result: reward per episode", headers, cells))
    text = console.export_text()
    assert "…" not in text, text
    assert max(len(line.rstrip()) for line in text.splitlines()) <= 100, text
    assert "Oracle*, no limits" in text and "100 / 100" in text
