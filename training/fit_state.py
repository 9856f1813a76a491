"""The work directory's record of a ``patchpose fit``: its inputs, its plan and the steps it has finished.

``fit_state.json`` holds ``inputs`` (what was asked: mesh, name, recipe, budget, ...), ``plan`` (the
scaled recipe and the throughput it was scaled with, fixed once measured), ``mesh`` (the prepared mesh's
summary), ``done`` (step name -> wall seconds, in the order finished) and ``notes`` (step name -> what
went wrong in a step that finished without its result, e.g. a model too far off to calibrate). It is
rewritten atomically after every step, so an interrupted fit resumes at the first step not in ``done``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

STATE_FILE = "fit_state.json"


class FitStateError(RuntimeError):
    """The work directory holds another fit, or its state file cannot be read."""


@dataclass
class FitState:
    """The state file's content (module docstring); :meth:`save` writes it to ``path``."""

    path: Path
    inputs: dict[str, Any]
    plan: dict[str, Any] | None = None
    mesh: dict[str, Any] | None = None
    done: dict[str, float] = field(default_factory=dict)
    notes: dict[str, str] = field(default_factory=dict)

    @classmethod
    def open(cls, work_dir: Path, inputs: dict[str, Any], resume: bool) -> FitState:
        """The state of ``work_dir``: new, or (``resume``) the existing one, which must have the same ``inputs``."""
        path = Path(work_dir) / STATE_FILE
        if not path.is_file():
            return cls(path, inputs)
        if not resume:
            raise FitStateError(
                f"{work_dir} holds a fit already: pass --resume to continue it, or choose another --work"
            )
        try:
            raw = json.loads(path.read_text())
            state = cls(
                path, raw["inputs"], raw.get("plan"), raw.get("mesh"), dict(raw.get("done", {})),
                dict(raw.get("notes", {})),
            )  # fmt: skip
        except (json.JSONDecodeError, KeyError, TypeError) as exc:
            raise FitStateError(f"{path} cannot be read ({exc}): remove the work directory to start again") from exc
        changed = sorted(k for k in set(inputs) | set(state.inputs) if inputs.get(k) != state.inputs.get(k))
        if changed:
            was = ", ".join(f"{k}={state.inputs.get(k)!r}" for k in changed)
            raise FitStateError(
                f"{work_dir} holds a fit started with {was}: --resume continues it with the same arguments"
            )
        return state

    def is_done(self, step: str) -> bool:
        return step in self.done

    def mark(self, step: str, seconds: float) -> None:
        self.done[step] = round(seconds, 1)
        self.save()

    def save(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        payload = {"inputs": self.inputs, "plan": self.plan, "mesh": self.mesh, "done": self.done, "notes": self.notes}
        tmp.write_text(json.dumps(payload, indent=2) + "\n")
        os.replace(tmp, self.path)
