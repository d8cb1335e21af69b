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

import yaml

from proppant_wf.errors import CaseError


def load_base(base: Any, folder: Path, error: type[CaseError] = CaseError) -> dict[str, Any]:
    """The case mapping of a ``base:`` entry (a copy; ``{}`` for none); a file is read relative to ``folder``.

    A file that cannot be read, is not YAML or holds no mapping raises ``error`` (one line naming ``base``).
    """
    if base is None:
        return {}
    if isinstance(base, dict):
        return copy.deepcopy(base)
    path = (Path(folder) / str(base)).resolve()
    try:
        loaded = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise error(f"base: case file {str(base)!r} cannot be read ({exc})") from None
    if not isinstance(loaded, dict):
        raise error(f"base: {str(base)!r} is not a case mapping")
    return loaded
