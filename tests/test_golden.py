"""Behaviour unchanged: the golden run (tests/golden.py) gives its stored final state and
observables bit for bit. A refactor must pass this as it is; a change meant to alter the model
rewrites the file (``python tests/golden.py``) and says so."""

import numpy as np

import golden


def test_golden_run_is_bit_for_bit_the_stored_one():
    stored = np.load(golden.PATH)
    got, timings = golden.run()
    assert timings["regrowths"] >= 1                   # the run covers a capacity regrowth
    assert got["state.torn"].any() and got["state.removed"].any()
    assert np.abs(got["state.rust"]).max() > 0 and np.abs(got["state.dust"]).max() > 0
    assert sorted(got) == sorted(stored.files)
    differ = {k: (got[k].shape, stored[k].shape) if got[k].shape != stored[k].shape else
              float(np.max(np.abs(got[k].astype(float) - stored[k].astype(float))))
              for k in stored.files
              if got[k].dtype != stored[k].dtype or not np.array_equal(got[k], stored[k])}
    assert not differ, f"arrays that changed (max |difference| or shapes): {differ}"
