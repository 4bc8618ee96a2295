"""The restructuring changed no output: ``clean`` writes the same bytes as the code before it (commit e0e1101).

``tests/data/golden_outputs.json`` was written by ``scripts/golden_outputs.py --write`` at e0e1101, before the
package was reorganized into pipeline/, cli/, colmap_io/ and datasets/. Each case is a ``colmap-linf`` command
run as a subprocess: the sample scene with every estimator and several options, and two real models from
../shared/data (a missing model fails the test; it is not skipped). With the numerical libraries of the
record, every file written must be byte-identical; with other versions the last bit of a coordinate may
differ, and then the removed observations must still be the same ones.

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
SAME_LIBRARIES = golden.environment() == RECORD["environment"]


@pytest.mark.parametrize("case", CASES)
def test_clean_writes_what_it_wrote_before_the_restructuring(case, tmp_path):
    assert (ROOT / golden.CASES[case][0]).exists(), f"{golden.CASES[case][0]} is missing: the record needs it"
    got, want = golden.run_case(case, tmp_path), RECORD["cases"][case]
    assert got["removed"] == want["removed"] and got["removed_sha256"] == want["removed_sha256"]
    assert sorted(got["files"]) == sorted(want["files"])
    if SAME_LIBRARIES:
        assert got["files"] == want["files"]


def test_the_record_was_written_with_these_libraries():
    # not a skip: if a library changed, the byte comparison above is off and this says so
    assert SAME_LIBRARIES, f"record {RECORD['environment']} != here {golden.environment()}"


def test_api_and_command_line_write_the_same_bytes(tmp_path):
    from colmap_linf import clean_model

    src = ROOT / golden.SAMPLE
    clean_model(src, tmp_path / "api")
    cli = golden.run_case("sample_default", tmp_path)
    api = {p.relative_to(tmp_path / "api").as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
           for p in sorted((tmp_path / "api").rglob("*")) if p.is_file()}
    assert api == cli["files"]
