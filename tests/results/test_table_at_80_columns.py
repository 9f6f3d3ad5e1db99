"""``bfc-results table`` in an 80-column terminal (issue 22): every label whole (a long one
wraps at its spaces, never inside a word), no line past 80 columns, the columns that are
the same in every row said once in the title, and the paper's columns only where a row can
be compared with the paper."""

from __future__ import annotations

import io

from rich.console import Console

from bfc.coordinator.results.table_terminal import print_table


def _row(label: str, paper: bool, in_paper: bool = True, generations: int = 6000,
         sensing: str = "published") -> dict:
    return {
        "variant": label.split()[0], "label": label, "in_paper": in_paper,
        "paper_row": "Bidirectional Ensemble TD(lambda)" if in_paper else None,
        "sensing": sensing, "generations": generations, "runs": 10,
        "converged_mean": 5.0912, "converged_ci95": 0.3011, "converged_se196": 0.2622,
        "evaluation_mean": 5.0876, "evaluation_ci95": 0.3456,
        "paper_configuration": paper, "paper_mean": 5.2 if paper else None,
        "paper_ci95": 0.23 if paper else None, "agrees_with_paper": True if paper else None,
        "common_parameters": "",
    }


def _printed(rows: list[dict], width: int) -> list[str]:
    out = io.StringIO()
    print_table(rows, "study.db", Console(file=out, width=width, color_system=None))
    return out.getvalue().splitlines()


def test_long_labels_stay_whole_at_80_columns() -> None:
    labels = ["bidi_ens_td_lambda population=30 reinserted=22",
              "sarsa_ens_td_lambda population=50 reinserted=37"]
    lines = _printed([_row(label, paper=False) for label in labels], 80)
    assert max(len(line) for line in lines) <= 80
    # a label too long for its column wraps at its spaces: every part whole, in order
    tokens = " ".join(lines).split()
    for label in labels:
        parts = label.split()
        first = tokens.index(parts[0])
        assert [token for token in tokens[first:] if token in parts] [:len(parts)] == parts
    text = "\n".join(lines)
    assert "5.09 ± 0.30" in text and "5.09 ± 0.35" in text
    # no row is the paper's configuration: no paper columns, and the title says why
    assert "(not the paper's config)" not in text
    assert "no row has the paper's configuration" in " ".join(lines)


def test_constant_columns_move_to_the_title() -> None:
    lines = _printed([_row("bidi_ens_td_lambda", paper=True), _row("no_critic", paper=True)], 80)
    title = " ".join(lines[:3])
    assert "published sensing" in title and "6000 generations" in title
    header = next(line for line in lines if "variant" in line)
    assert "sensing" not in header and "generations" not in header
    assert "paper" in header and "overlap" in header
    assert "paper row" not in header  # only from 120 columns on
    assert max(len(line) for line in lines) <= 80


def test_differing_columns_stay_and_wide_terminals_show_more() -> None:
    rows = [_row("bidi_ens_td_lambda", paper=True),
            _row("bidi_ens_td_lambda", paper=False, generations=2000, sensing="corrected")]
    lines = _printed(rows, 160)
    header = next(line for line in lines if "variant" in line)
    assert "sensing" in header and "generations" in header and "paper row" in header
    assert any("yes (5.09 ± 0.26)" in line for line in lines)  # our 1.96 SE beside the paper's
    narrow = _printed(rows, 80)
    assert max(len(line) for line in narrow) <= 80
    assert not any("(5.09 ± 0.26)" in line for line in narrow)


def test_variants_not_in_the_paper_get_their_own_table() -> None:
    lines = _printed([_row("bidi_ens_td_lambda", paper=True),
                      _row("trajwise_kalman", paper=False, in_paper=False)], 80)
    start = next(index for index, line in enumerate(lines) if "not in the paper" in line)
    assert any("trajwise_kalman" in line for line in lines[start:])
    assert not any("trajwise_kalman" in line for line in lines[:start])
