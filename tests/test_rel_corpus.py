"""Reliability (issue 6): a corpus of random models (``tests/corpus.py``,
fixed seed; the first 60 here, all 200 in ``bench/bench_reliability.py``)
through ``pydesign generate``. Every model either emits a
certified folder that compiles with the strict -Werror flags and passes
``check.check`` (bit-exact vs the integer model on 2000 random steps), or
stops with exit code 2 and one line ``pydesign: error: ...`` having
written nothing. Zero tracebacks. One test per case, so that
pytest-xdist spreads them over the workers.

Counts by outcome: ``python bench/bench_reliability.py`` (README table).
"""
from __future__ import annotations

import collections

import pytest

import corpus

N_CASES = 60      # the suite's share of the corpus (the bench runs 200; --quick also 60)
SEED = 20240606


# One test per case: a case costs 0-40 s of CPU (the format search and the
# certificate's error bounds of its model), so single cases let worksteal
# even out the workers' ends (chunks of three were up to ~90 s of CPU).
@pytest.mark.parametrize("i", range(N_CASES))
def test_corpus_case(tmp_path, i):
    o = corpus.evaluate(corpus.case(i, SEED), tmp_path / f"c{i}")
    assert o.ok, f"{o.name} [{o.intent}]: {o.category}: {o.message}"
    print(f"\ncase {i}: {o.category}")
    if o.category == "certified, bit-exact":
        assert o.steps == 2000 and o.message.startswith("PASS")
    else:
        assert o.message.startswith("pydesign: error: ") and "\n" not in o.message


def test_corpus_spans_the_required_space():
    """1-8 thermal nodes (+ sensor), 1-6 modes, both model kinds, every
    intent, random word lengths; deterministic for the seed."""
    cs = corpus.cases(N_CASES, SEED)
    assert len(cs) == N_CASES == len({c.toml for c in cs})
    thermal = [c for c in cs if c.kind == "thermal"]
    assert {c.n_states - 1 for c in thermal} == set(range(1, 9))
    assert {c.n_modes for c in cs} == set(range(1, 7))
    assert {c.kind for c in cs} == {"thermal", "statespace"}
    assert {c.intent for c in cs} == {i for i, _ in corpus.INTENTS}
    bits = collections.Counter((t.split("coef_bits = ")[1].split()[0]) for t in (c.toml for c in cs))
    assert len(bits) >= 8
    assert corpus.case(17, SEED) == cs[17]
