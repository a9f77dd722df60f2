"""Legacy pickles: numpy arrays and containers load; anything that would run code is refused."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest

from nemo_lab.core.errors import DataError
from nemo_lab.data.sources.safe_pickle import load_restricted_pickle


def test_numpy_payload_loads(tmp_path):
    payload = {"frame_id": np.arange(5), "bbox": np.ones((5, 4)), "meta": [1, 2.0, "x", (3,)]}
    path = tmp_path / "ok.pkl"
    path.write_bytes(pickle.dumps(payload))
    loaded = load_restricted_pickle(path, 1 << 20)
    np.testing.assert_array_equal(loaded["bbox"], payload["bbox"])
    assert loaded["meta"] == payload["meta"]


class _Exploit:
    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


class _ExploitEval:
    def __reduce__(self):
        return (eval, ("__import__('os').getcwd()",))


@pytest.mark.parametrize("exploit", ["system", "eval"])
def test_code_running_pickle_is_refused_and_nothing_runs(tmp_path, exploit):
    marker = tmp_path / "pwned"
    obj = _Exploit(str(marker)) if exploit == "system" else _ExploitEval()
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"frame_id": np.arange(3), "x": obj}))
    with pytest.raises(DataError) as err:
        load_restricted_pickle(path, 1 << 20)
    assert "evil.pkl" in str(err.value) and "refused" in str(err.value)
    assert not marker.exists()


def test_truncated_pickle_is_a_data_error(tmp_path):
    path = tmp_path / "cut.pkl"
    path.write_bytes(pickle.dumps({"bbox": np.ones((50, 4))})[:40])
    with pytest.raises(DataError, match=r"cut\.pkl: file: truncated or corrupt"):
        load_restricted_pickle(path, 1 << 20)
