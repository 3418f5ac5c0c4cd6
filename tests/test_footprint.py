"""The generated controllers' memory footprint, measured from the compiler (codegen/footprint.py).

Checks the embedded rules that are properties of the compiled object, not of the source text: no
mutable globals (data + bss = 0 in both controller objects), no unbounded stack frame, and RAM equal to
the structs the caller owns.  Every catalogue model (compiles each controller once more, ~1 s each)."""
import pytest

import safegen.models as catalogue
from safegen import footprint


@pytest.mark.parametrize("name", catalogue.names())
def test_controller_has_no_globals_and_a_bounded_stack(name):
    m = catalogue.load(name)
    fp = footprint.controller_footprint(m)
    assert fp["data_bytes"] == 0 and fp["bss_bytes"] == 0, fp       # state lives in the caller's structs
    assert not fp["stack_dynamic"], fp
    assert 0 < fp["stack_frame_max_bytes"] <= fp["stack_bound_bytes"] < 64 * 1024
    assert fp["work_bytes_in_state"] < fp["state_bytes"]
    assert fp["ram_bytes"] == fp["params_bytes"] + fp["state_bytes"]
    assert fp["code_text_bytes"] > 0 and fp["stack_step_frame_bytes"] is not None


def test_parsers():
    su = ("a.c:12:5:foo\t48\tstatic\n"
          "a.c:30:6:bar.constprop\t144\tdynamic,bounded\n")
    assert footprint.parse_stack_usage(su) == [("foo", 48, "static"), ("bar.constprop", 144, "dynamic,bounded")]
    size = ("   text\t   data\t    bss\t    dec\t    hex\tfilename\n"
            "   6000\t      0\t      0\t   6000\t   1770\ta.o\n"
            "    379\t      8\t     16\t    403\t    193\tb.o\n")
    assert footprint.parse_size(size) == {"text": 6379, "data": 8, "bss": 16}


def test_history_stack_capacity_sets_the_ram(tmp_path):
    """A board with less RAM declares P_MAX = P: the Panda controller's state shrinks by the 50 unused slots
    of 7 x 50 doubles (140000 B); a capacity below P is refused."""
    import numpy as np

    from safegen import export
    from safegen.errors import DeclarationError
    from safegen.models.blf_cl_robots import chapter2_model
    args = dict(q_mid=(0.0, -0.3, 0.0, -2.0, 0.0, 1.6, 0.8), amp=np.full(7, 0.4), omega=np.full(7, 0.5),
                duration=1.0)
    small = chapter2_model("panda_small_stack", "panda", capacity=50, **args)
    export.write(small, tmp_path)
    fp = footprint.controller_footprint(small, tmp_path)
    default = footprint.controller_footprint(catalogue.load("blf_cl_panda"))
    assert default["state_bytes"] - fp["state_bytes"] >= 50 * 7 * 50 * 8
    with pytest.raises(DeclarationError, match="capacity"):
        chapter2_model("panda_bad_stack", "panda", capacity=10, **args)
