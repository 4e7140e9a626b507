"""Reliability (issue 6): a corpus of random models (``tests/corpus.py``,
fixed seed; the first 60 here, all 200 in ``bench/bench_reliability.py``)
through ``pydesign generate``. Every model either emits a
certified folder that compiles with the strict -Werror flags and passes
``check.check`` (bit-exact vs the integer model on 2000 random steps), or
stops with exit code 2 and one line ``pydesign: error: ...`` having
written nothing. Zero tracebacks. The cases run in chunks so that
pytest-xdist spreads them over the workers.

Counts by outcome: ``python bench/bench_reliability.py`` (README table).
"""
from __future__ import annotations

import collections

import pytest

import corpus

N_CASES = 60      # the suite's share of the corpus (the bench runs 200; --quick also 60)
CHUNK = 3
SEED = 20240606


@pytest.mark.parametrize("chunk", range(N_CASES // CHUNK))
def test_corpus_chunk(tmp_path, chunk):
    outs = [corpus.evaluate(corpus.case(i, SEED), tmp_path / f"c{i}") for i in
            range(chunk * CHUNK, (chunk + 1) * CHUNK)]
    bad = [o for o in outs if not o.ok]
    report = "\n".join(f"{o.name} [{o.intent}]: {o.category}: {o.message}" for o in bad)
    assert not bad, report
    counts = collections.Counter(o.category for o in outs)
    print(f"\nchunk {chunk}: {dict(counts)}")
    for o in outs:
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
