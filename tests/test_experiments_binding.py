"""The named-fruit probe: it finds a named item when the tokens show it, and not from noise."""

import pytest
import torch

from experiments.binding import fit_query_probe, parse_view_sets, query_ids, write_binding_report
from leapbot_lite.config import ConfigError


def scenes(n=1000, seed=0):
    """4 items on distinct cells of a 4x4 grid; a cell's token is its item's one-hot (+ noise);
    the target is the xy of the named item's cell."""
    g = torch.Generator().manual_seed(seed)
    cells = torch.stack(torch.meshgrid(torch.arange(4.0), torch.arange(4.0), indexing="ij"), -1)
    cells = 0.1 * cells.reshape(16, 2)
    X = 0.05 * torch.randn(n, 16, 8, generator=g)
    q = torch.randint(4, (n,), generator=g)
    Y = torch.empty(n, 2)
    for i in range(n):
        where = torch.randperm(16, generator=g)[:4]
        X[i, where, torch.arange(4)] += 1.0
        Y[i] = cells[where[q[i]]]
    return X, q, Y


def test_probe_finds_the_named_item_and_fails_without_the_name():
    # (with 300 scenes instead of 900 this probe memorises: held-out error = the baseline)
    X, q, Y = scenes()
    named = fit_query_probe(X, q, Y, n_test=100, steps=1000)
    assert named["n_train"] == 900 and named["mean_baseline_m"] > 0.1
    assert named["heldout_error_m"] < 0.25 * named["mean_baseline_m"], named
    blind = fit_query_probe(X, torch.zeros_like(q), Y, n_test=100, steps=1000)
    assert blind["heldout_error_m"] > 0.6 * blind["mean_baseline_m"], blind
    # a query given as a vector (a text encoder's pooled instruction): the name as a noisy code
    codes = torch.randn(4, 16, generator=torch.Generator().manual_seed(1))
    encoded = fit_query_probe(X, codes[q], Y, n_test=100, steps=1000)
    assert encoded["heldout_error_m"] < 0.25 * encoded["mean_baseline_m"], encoded


def test_query_ids_and_report(tmp_path):
    assert query_ids(["b", "a", "b", "c"]).tolist() == [0, 1, 0, 2]
    row = {"n_train": 850, "n_test": 150, "train_error_m": 0.01, "mean_baseline_m": 0.167}
    rows = [{"representation": "jepa", "views": ["wrist"], "query": "instruction",
             "heldout_error_m": 0.151, **row},
            {"representation": "jepa", "views": ["wrist"], "query": "fruit",
             "heldout_error_m": 0.019, **row}]
    md = write_binding_report({"command": "x", "steps": 5, "rows": rows}, tmp_path / "b")[1]
    assert "| jepa | wrist | 0.151 (0.010) | 0.019 (0.010) |" in md.read_text()
    assert "850 train / 150 held-out" in md.read_text()
    rows[1]["n_queries"], rows[0]["n_queries"] = 4, 12
    rows.append({**rows[0], "query": "minilm encoding", "heldout_error_m": 0.05})
    md = write_binding_report({"command": "x", "steps": 5, "rows": rows}, tmp_path / "b")[1]
    assert ("| query: whole instruction (12 strings) | query: fruit word (4 names) | "
            "query: minilm encoding (12 strings) |") in md.read_text()
    assert "| jepa | wrist | 0.151 (0.010) | 0.019 (0.010) | 0.050 (0.010) |" in md.read_text()


def test_instruction_encodings_pool_each_string_once():
    from experiments.binding import instruction_encodings

    texts = ["put the apple in the bowl", "put the pear in the bowl", "put the apple in the bowl"]
    e = instruction_encodings(texts, "hashed")
    assert e.shape == (3, 64) and torch.equal(e[0], e[2]) and not torch.equal(e[0], e[1])


def test_view_sets_parse_and_an_empty_set_is_refused():
    assert parse_view_sets("third,wrist,third+wrist") == (("third",), ("wrist",),
                                                          ("third", "wrist"))
    for bad in ("", ",", "third,+"):
        with pytest.raises(ConfigError, match="--views"):
            parse_view_sets(bad)
