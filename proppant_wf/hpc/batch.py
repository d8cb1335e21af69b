"""The executor sections of a sweep file (``slurm:``, ``pbs:``, ``local:``), checked before anything is written.

Every string that reaches a batch script (``#SBATCH --time=...``, ``#PBS -l walltime=...``) is matched as a
whole against a strict pattern (``re.fullmatch``: a trailing newline, which ``$`` would let through, is
refused, so no value can add a line to the script), and a time must be a string in Slurm's formats: YAML 1.1
reads an unquoted ``2:00:00`` as the integer 7200, which Slurm would take as 7200 minutes, so an integer time
is refused with the advice to quote it. :func:`check_batch` is called when the sweep file is read (so ``pwf
sweep --dry-run`` refuses a bad section too) and again by the executors.
"""

from __future__ import annotations

import re
from typing import Any

from proppant_wf.case import CaseError
from proppant_wf.case.loading import key_text, show

_NAME = re.compile(r"[A-Za-z0-9_.-]{1,64}")
#: Slurm's time formats (``sbatch --time``): minutes, minutes:seconds, hours:minutes:seconds, days-hours,
#: days-hours:minutes, days-hours:minutes:seconds; PBS's walltime ([[hours:]minutes:]seconds) is a subset.
_TIME = re.compile(r"\d{1,7}(:\d{2}){0,2}|\d{1,4}-\d{1,2}(:\d{2}){0,2}")
_MEMORY = re.compile(r"\d{1,9}[KMGT]?")

#: field -> (pattern, what it allows, whether a YAML integer is taken as its digits)
_FIELDS: dict[str, tuple[re.Pattern[str], str, bool]] = {
    "partition": (_NAME, "letters, digits, _ . - (at most 64)", True),
    "account": (_NAME, "letters, digits, _ . - (at most 64)", True),
    "queue": (_NAME, "letters, digits, _ . - (at most 64)", True),
    "time": (_TIME, "minutes, M:S, H:M:S, D-H, D-H:M or D-H:M:S, quoted", False),
    "memory": (_MEMORY, "a number with K, M, G or T, e.g. 8G", True),
}
#: the fields each scheduler's template has (PBS calls Slurm's partition a queue and takes either)
SCHEDULER_FIELDS = {"slurm": ("account", "cpus", "memory", "partition", "time"),
                    "pbs": ("account", "cpus", "memory", "partition", "queue", "time")}
LOCAL_FIELDS = ("jobs",)


def check_batch(scheduler: str, settings: Any) -> dict[str, Any]:
    """The ``slurm:`` or ``pbs:`` section as the template reads it (strings, and ``cpus`` an integer).

    Raises :class:`CaseError` (one line naming ``<scheduler>.<field>``, the value and what is allowed).
    """
    section = _section(settings, scheduler)
    allowed = SCHEDULER_FIELDS[scheduler]
    out: dict[str, Any] = {}
    for key, value in section.items():
        if key not in allowed:
            raise CaseError(f"{scheduler}.{key_text(key)}: unknown field; allowed: {', '.join(allowed)}")
        if value is None:
            continue
        if key == "cpus":
            out[key] = _count(value, f"{scheduler}.cpus")
            continue
        pattern, words, integer_ok = _FIELDS[key]
        if isinstance(value, int) and not isinstance(value, bool) and integer_ok:
            value = str(value)
        if key == "time" and isinstance(value, int) and not isinstance(value, bool):
            raise CaseError(f"{scheduler}.time: {value} is an integer (YAML reads an unquoted 2:00:00 as 7200); "
                            f"quote the time: time: \"2:00:00\"")
        if not isinstance(value, str) or not pattern.fullmatch(value):
            raise CaseError(f"{scheduler}.{key}: {show(value)} is not allowed ({words})")
        out[key] = value
    if "partition" in out and "queue" in out:
        raise CaseError(f"{scheduler}.queue: give the queue once (queue or partition, not both)")
    return out


def check_local(settings: Any) -> dict[str, Any]:
    """The ``local:`` section: ``jobs``, the pool size (``pwf sweep --jobs`` overrides it)."""
    section = _section(settings, "local")
    for key in section:
        if key not in LOCAL_FIELDS:
            raise CaseError(f"local.{key_text(key)}: unknown field; allowed: {', '.join(LOCAL_FIELDS)}")
    return {"jobs": _count(section["jobs"], "local.jobs")} if section.get("jobs") is not None else {}


def _section(settings: Any, name: str) -> dict[str, Any]:
    if settings is None:
        return {}
    if not isinstance(settings, dict):
        raise CaseError(f"{name}: must be a mapping of fields, got {show(settings)}")
    return settings


def _count(value: Any, field: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 1024:
        raise CaseError(f"{field}: {show(value)} is out of range; allowed integers 1 to 1024")
    return value
