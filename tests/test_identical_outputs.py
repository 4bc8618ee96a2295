"""No unintended output change: ``clean`` writes the same bytes as the code that wrote the record.

``tests/data/golden_outputs.json`` is written by ``scripts/golden_outputs.py --write`` (first at e0e1101,
before the package was reorganized; rewritten when a change alters the output on purpose, which its commit
says). Each case is a ``colmap-linf`` command run as a subprocess: the sample scene with every estimator and
several options, and two real models from ../shared/data (a missing model fails the test; it is not
skipped). In the record's environment (the numerical libraries and the BLAS kernels, which
``golden_outputs.blas_kernels`` pins to OpenBLAS's Haswell kernels on any x86-64 CPU with AVX2) every file
written must be byte-identical and the removed observations the same ones. Elsewhere the last bit of a
coordinate may differ and with it an observation at the threshold (seen, before the kernels were pinned: 3 of
17 cases wrote other bytes on an AMD EPYC than on the Intel Xeon of the first record, and clean-partitioned
removed 519 observations instead of 507, and 507 again with the AVX-512 kernels of a Zen 4 EPYC, 34
observations apart: more than the tolerance below): the same files must be written and the removed
observations may differ from the record's in at most ``max(2, 3%)`` of them (the symmetric difference of the
two sets).

Also: the Python API and the command line write the same bytes.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RECORD = json.loads((ROOT / "tests" / "data" / "golden_outputs.json").read_text())
_spec = importlib.util.spec_from_file_location("golden_outputs", ROOT / "scripts" / "golden_outputs.py")
golden = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(golden)

# every recorded case but sample_sh, which takes about 8 minutes on 2 cores (its L-inf levels); run it with
# python scripts/golden_outputs.py --check tests/data/golden_outputs.json --case sample_sh
CASES = sorted(set(golden.CASES) - {"sample_sh"})
SAME_ENVIRONMENT = golden.environment() == RECORD["environment"]


@pytest.mark.parametrize("case", CASES)
def test_clean_writes_what_the_record_holds(case, tmp_path):
    assert (ROOT / golden.CASES[case][0]).exists(), f"{golden.CASES[case][0]} is missing: the record needs it"
    got, want = golden.run_case(case, tmp_path), RECORD["cases"][case]
    assert sorted(got["files"]) == sorted(want["files"])
    if SAME_ENVIRONMENT:
        assert got["removed"] == want["removed"] and got["removed_sha256"] == want["removed_sha256"]
        assert got["files"] == want["files"]
    else:
        a, b = set(got["removed_pairs"].split()), set(want["removed_pairs"].split())
        assert len(a ^ b) <= max(2, 0.03 * want["removed"]), (len(a), len(b), len(a ^ b))


def test_the_record_was_written_in_this_environment():
    # a skip, not a failure: another library release (or a CPU without AVX2) is not a defect of the code; the skip
    # says that the byte comparison above did not run here (rewrite the record with the code that wrote it to run it)
    if not SAME_ENVIRONMENT:
        pytest.skip(f"bytes not compared: record {RECORD['environment']} != here {golden.environment()}")


def test_api_and_command_line_write_the_same_bytes(tmp_path):
    from colmap_linf import clean_model

    src = ROOT / golden.SAMPLE
    clean_model(src, tmp_path / "api")
    cli = golden.run_case("sample_default", tmp_path, pin_blas=False)  # the BLAS kernels of this process
    api = {p.relative_to(tmp_path / "api").as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
           for p in sorted((tmp_path / "api").rglob("*")) if p.is_file()}
    assert api == cli["files"]
