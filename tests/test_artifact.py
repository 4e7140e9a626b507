"""codegen/artifact: the one owner of the design.json format -- what emit
writes is what load reads back (byte for byte), and a missing, unknown or
foreign version or a malformed file is one line (exit 2 via the CLI)."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from pydesign.codegen import artifact
from pydesign.errors import DesignError
from synthetic import VARIANTS, synthetic_result


def test_roundtrip_is_byte_identical(emitted, tmp_path):
    out = emitted("phys32")
    text = (out / "design.json").read_text(encoding="ascii")
    art = artifact.load(out)
    assert art.text() == text
    doc = json.loads(text)
    assert doc["format"] == artifact.FORMAT and doc["format_version"] == artifact.FORMAT_VERSION
    assert list(doc)[:3] == ["format", "format_version", "generator"]
    path = artifact.save(tmp_path, art)
    assert path == tmp_path / "design.json" and path.read_text(encoding="ascii") == text
    assert artifact.load(path).text() == text                      # a file path works too
    # the typed view agrees with the pipeline result it was written from
    res = synthetic_result(**VARIANTS["phys32"])
    q = res.quantized
    assert art.prefix == res.prefix and art.backend == "fixed" and art.n_modes == q.n_modes
    assert art.n_states == q.n_states and art.n_inputs == q.n_api_inputs
    assert art.output.frac_bits == q.f_T and art.estimate_index == q.estimate_index
    assert all(np.array_equal(md.coef, q.coef[k]) for k, md in enumerate(art.modes))
    with pytest.raises(ValueError):
        art.modes[0].coef[0, 0] = 1                                 # read-only tables


def _mutations():
    def drop(key):
        return lambda d: {k: v for k, v in d.items() if k != key}

    def put(key, value):
        return lambda d: dict(d, **{key: value})

    def short_row(d):
        modes = [dict(md) for md in d["modes"]]
        modes[0]["coef"] = [row[:-1] for row in modes[0]["coef"]]
        return dict(d, modes=modes)

    def bad_index(d):
        return dict(d, estimate=dict(d["estimate"], state_index=99))

    return {
        "no version": (drop("format_version"), "no format_version"),
        "future version": (put("format_version", artifact.FORMAT_VERSION + 1), "is not supported"),
        "version as text": (put("format_version", str(artifact.FORMAT_VERSION)), "is not supported"),
        "old format": (lambda d: {"format": "pydesign-observer/1", **drop("format_version")(drop("format")(d))},
                       "older pydesign"),
        "foreign format": (put("format", "pydesign-sweep/1"), "not a pydesign observer"),
        "no format": (drop("format"), "not a pydesign observer"),
        "a list": (lambda d: [d], "top level is a JSON list"),
        "missing prefix": (drop("prefix"), "missing key 'prefix'"),
        "short table": (short_row, "modes: a table has shape"),
        "bad estimate": (bad_index, "state_index 99"),
        "unknown backend": (put("backend", "float16"), "unknown backend"),
    }


MUTATIONS = _mutations()


@pytest.mark.parametrize("case", sorted(MUTATIONS))
def test_bad_documents_are_one_line_errors(emitted, tmp_path, case):
    mutate, needle = MUTATIONS[case]
    doc = json.loads((emitted("phys16") / "design.json").read_text())
    path = tmp_path / "design.json"
    path.write_text(json.dumps(mutate(doc)))
    with pytest.raises(DesignError) as e:
        artifact.load(tmp_path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg and needle in msg, msg


@pytest.mark.parametrize("raw,needle", [(b"{\"format\": ", "invalid JSON"), (b"\xff\xfe{}", "not UTF-8"),
                                        (b"[" * 100000 + b"]" * 100000, "design.json")])
def test_not_json_is_a_one_line_error(tmp_path, raw, needle):
    (tmp_path / "design.json").write_bytes(raw)
    with pytest.raises(DesignError) as e:
        artifact.load(tmp_path / "design.json")
    assert "\n" not in str(e.value) and needle in str(e.value), str(e.value)


def test_cli_check_refuses_an_unknown_version(emitted, tmp_path):
    """``pydesign check`` on a folder whose design.json has another version:
    exit 2, one line, nothing written or changed."""
    out = tmp_path / "obs"
    shutil.copytree(emitted("phys16"), out)
    doc = json.loads((out / "design.json").read_text())
    doc["format_version"] = 99
    (out / "design.json").write_text(json.dumps(doc))
    before = sorted((p.relative_to(tmp_path), p.stat().st_mtime_ns) for p in tmp_path.rglob("*"))
    env = {k: v for k, v in os.environ.items() if k != "PYDESIGN_DEBUG"}
    r = subprocess.run([sys.executable, "-m", "pydesign", "check", str(out)], capture_output=True, text=True,
                       env=env, timeout=120)
    err = r.stderr.strip()
    assert r.returncode == 2 and "\n" not in err and "Traceback" not in r.stderr, r.stderr
    assert err.startswith("pydesign: error: ") and "format_version 99 is not supported" in err, err
    assert sorted((p.relative_to(tmp_path), p.stat().st_mtime_ns) for p in tmp_path.rglob("*")) == before
