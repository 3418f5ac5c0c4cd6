"""Status codes returned by every generated ``init``/``step`` (and by the Python reference).

A non-zero status below :data:`ADVISORY_MIN` means the step did not produce a new command: the
command output holds the last valid command and the controller state is left exactly as before the
call (steps are transactional).

Codes from :data:`ADVISORY_MIN` up are *advisory*: the step did produce a new, valid command and
committed its state, but not the regular one (e.g. the safety QP was infeasible and the braking
command of Remark 4.1 was applied instead).  Both simulators continue the run on an advisory code.
"""

OK = 0
NONFINITE_INPUT = 1     #: a measurement or reference entry is NaN or infinite
OUTSIDE_SET = 2         #: the tracking error left the BLF performance set (the BLF is singular there)
NONFINITE_OUTPUT = 3    #: the computed command or estimate is not finite (nothing was committed)
NUMERIC = 4             #: a linear solve failed (matrix not positive definite)
NOT_INITIALISED = 5     #: step called before a successful init
BAD_PARAMS = 6          #: init found parameters it cannot run with (e.g. P above capacity)
BRAKING = 7             #: advisory: safety QP infeasible or unsolved; the braking command (Remark 4.1) was applied

#: codes >= ADVISORY_MIN come with a valid new command (the run continues)
ADVISORY_MIN = 7

NAMES = {
    OK: "ok",
    NONFINITE_INPUT: "nonfinite_input",
    OUTSIDE_SET: "outside_set",
    NONFINITE_OUTPUT: "nonfinite_output",
    NUMERIC: "numeric_failure",
    NOT_INITIALISED: "not_initialised",
    BAD_PARAMS: "bad_params",
    BRAKING: "braking",
}


def advisory(code: int) -> bool:
    """True for codes that come with a valid new command (the run continues)."""
    return int(code) >= ADVISORY_MIN


def name(code: int) -> str:
    return NAMES.get(int(code), f"unknown_{int(code)}")


def c_defines(prefix: str) -> list[tuple[str, int, str]]:
    """(macro, value, comment) triples for the generated C headers."""
    docs = {
        OK: "step produced a new command",
        NONFINITE_INPUT: "NaN/Inf in measurement or reference; command held, state unchanged",
        OUTSIDE_SET: "tracking error outside the BLF performance set; command held",
        NONFINITE_OUTPUT: "computed command not finite; command held, state unchanged",
        NUMERIC: "linear solve failed; command held, state unchanged",
        NOT_INITIALISED: "step before successful init",
        BAD_PARAMS: "init rejected the parameters",
        BRAKING: "advisory: QP infeasible/unsolved, braking command (Remark 4.1) applied; state advanced",
    }
    return [(f"{prefix.upper()}_STATUS_{NAMES[c].upper()}", c, docs[c]) for c in sorted(NAMES)]
