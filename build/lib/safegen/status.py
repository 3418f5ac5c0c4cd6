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
BAD_PARAMS = 6          #: init found a parameter outside its declared domain (``<model>_param_name`` names it)
IMPLAUSIBLE_INPUT = 7   #: a measurement or reference entry is outside its declared physical range
BRAKING = 8             #: advisory: safety QP infeasible or unsolved; the braking command (Remark 4.1) was applied
COMMAND_LIMITED = 9     #: advisory: the command was saturated at the declared actuator limits

#: codes >= ADVISORY_MIN come with a valid new command (the run continues)
ADVISORY_MIN = 8

NAMES = {
    OK: "ok",
    NONFINITE_INPUT: "nonfinite_input",
    OUTSIDE_SET: "outside_set",
    NONFINITE_OUTPUT: "nonfinite_output",
    NUMERIC: "numeric_failure",
    NOT_INITIALISED: "not_initialised",
    BAD_PARAMS: "bad_params",
    IMPLAUSIBLE_INPUT: "implausible_input",
    BRAKING: "braking",
    COMMAND_LIMITED: "command_limited",
}


def advisory(code: int) -> bool:
    """True for codes that come with a valid new command (the run continues)."""
    return int(code) >= ADVISORY_MIN


def name(code: int) -> str:
    return NAMES.get(int(code), f"unknown_{int(code)}")


#: what each code means (the comments of the generated C headers, ``safegen run``'s exit reason)
DOCS = {
    OK: "step produced a new command",
    NONFINITE_INPUT: "NaN/Inf in measurement or reference; command held, state unchanged",
    OUTSIDE_SET: "tracking error outside the BLF performance set; command held",
    NONFINITE_OUTPUT: "computed command not finite; command held, state unchanged",
    NUMERIC: "linear solve failed; command held, state unchanged",
    NOT_INITIALISED: "step before successful init",
    BAD_PARAMS: "init rejected the parameters",
    IMPLAUSIBLE_INPUT: "measurement or reference outside its declared physical range; command held, state unchanged",
    BRAKING: "advisory: QP infeasible/unsolved, braking command (Remark 4.1) applied; state advanced",
    COMMAND_LIMITED: "advisory: command saturated at the declared actuator limits; state advanced",
}


def c_defines(prefix: str) -> list[tuple[str, int, str]]:
    """(macro, value, comment) triples for the generated C headers."""
    return [(f"{prefix.upper()}_STATUS_{NAMES[c].upper()}", c, DOCS[c]) for c in sorted(NAMES)]


def describe(status_name: str) -> str:
    """What a status name (``summary.json``'s ``status``) means; '' for names that are not codes."""
    codes = {v: k for k, v in NAMES.items()}
    return DOCS.get(codes.get(status_name, -1), "")


def _contiguous() -> None:
    # The generated status-name tables are indexed by code: codes must be 0..len-1.
    assert sorted(NAMES) == list(range(len(NAMES))), "status codes must be contiguous from 0"


_contiguous()
