"""Property-based fuzzing of the PCD, MCAP and model readers (issue 14), at a fixed budget.

Damaged copies of the real files in ``../shared/data`` (the seeds and operations of
``benchmarks/fuzz_readers.py``, which runs many more cases by hand) go through each reader.
For every case: a result or the project's typed error, in one line naming the file, and a
peak traced memory under 10 x the file's size plus the documented fixed allowance. Hypothesis
draws the operations with a fixed seed (``derandomize``), so a run is reproducible and a
failure shrinks to a small case.
"""

from __future__ import annotations

import importlib.util
import logging
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

PROJECT_ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("fuzz_readers", PROJECT_ROOT / "benchmarks" / "fuzz_readers.py")
assert _spec is not None and _spec.loader is not None
fuzz = importlib.util.module_from_spec(_spec)
sys.modules["fuzz_readers"] = fuzz  # dataclasses look their module up while it loads
_spec.loader.exec_module(fuzz)

# Cases per reader (the whole budget: about 20 s for the three on this machine class).
BUDGET = {"pcd": 2000, "mcap": 1500, "model": 1500}


@pytest.fixture(scope="module")
def seeds(shared_data, rosbag2_mcap, tmp_path_factory):
    data = shared_data("pcl/bun0.pcd").parent.parent
    for rel in ("pcl/curve_close.pcd", "pcl/colored_cloud.pcd", "pcl/milk_color.pcd", "mosd/learn0.pcd",
                "mosd/learn33.pcd", "mcap/ouster_os1_64_ros1.mcap", "mcap/ouster_os1_64_ros2_derived.mcap"):
        shared_data(rel)  # under CI=true a missing seed fails, elsewhere skips
    return {
        "pcd": fuzz.pcd_seeds(data),
        "mcap": fuzz.mcap_seeds(data, rosbag2=rosbag2_mcap),
        "model": fuzz.model_seeds(data, tmp_path_factory.mktemp("models")),
    }


def _ops(reader: str):
    choices = fuzz.BYTE_OPS + fuzz.EXTRA_OPS[reader]
    op = st.tuples(st.sampled_from(choices), st.floats(0, 1, exclude_max=True), st.integers(0, 2**16 - 1))
    return st.lists(op, min_size=1, max_size=4)


@pytest.mark.slow
@pytest.mark.parametrize("reader", fuzz.READERS)
def test_damaged_real_files_give_results_or_one_typed_line(reader, seeds, tmp_path, caplog):
    caplog.set_level(logging.CRITICAL)  # thousands of damage warnings are expected here
    logging.getLogger("rosout").setLevel(logging.CRITICAL)
    path = tmp_path / f"case.{'npz' if reader == 'model' else reader}"
    outcomes = {"ok": 0, "error": 0, "bug": 0}
    names = [name for name, _ in seeds[reader]]

    @settings(max_examples=BUDGET[reader], derandomize=True, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(which=st.sampled_from(range(len(names))), ops=_ops(reader))
    def case(which, ops):
        data = fuzz.apply_ops(reader, seeds[reader][which][1], ops)
        path.write_bytes(data)
        outcome = fuzz.run_case(reader, path)
        outcomes[outcome.kind] += 1
        problems = fuzz.problems_of(outcome, path, len(data))
        assert not problems, f"{names[which]} {ops}: {problems}"

    case()
    # both outcomes were exercised: the damage reached the parsers, not only the magic bytes
    assert outcomes["ok"] > 0.02 * BUDGET[reader] and outcomes["error"] > 0.3 * BUDGET[reader], outcomes
