"""The base case of a sweep or a study: the one reader of their ``base:`` entry.

``base:`` is either a case mapping written in place or the path of a case file relative to the sweep's or
study's own file. Sweeps (:mod:`proppant_wf.hpc.sweep`) and studies (:mod:`proppant_wf.evidence.measurements`)
read it here and then change it point by point or series by series; the result is validated as a whole case
(:func:`proppant_wf.case.from_dict`) by the caller.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

from proppant_wf.case.loading import load_yaml, show
from proppant_wf.errors import CaseError


def load_base(base: Any, folder: Path, error: type[CaseError] = CaseError, field: str = "base") -> dict[str, Any]:
    """The case mapping of a ``base:`` entry (a copy; ``{}`` for none); a file is read relative to ``folder``.

    A file that cannot be read, is not UTF-8 or YAML, or holds no mapping raises ``error`` (one line naming
    ``field`` and the file); so does an entry that is neither a mapping nor a path.
    """
    if base is None:
        return {}
    if isinstance(base, dict):
        return copy.deepcopy(base)
    if not isinstance(base, str) or not base.strip():
        raise error(f"{field}: {show(base)} must be a case mapping or the path of a case file")
    path = Path(folder) / base
    loaded = load_yaml(path, f"{field}: case file {show(base)}", error)
    if loaded is None:
        return {}
    if not isinstance(loaded, dict):
        raise error(f"{field}: {show(base)} is not a case mapping (it holds a {type(loaded).__name__})")
    return loaded
