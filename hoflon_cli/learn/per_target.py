"""One model per target grade, stored as one artifact (``condition = "per-target"``, method.md §5.5).

A model conditioned by its features (``condition = "target"``) has to learn from the data
when the target matters; trees that split first on errors and inputs mix the returns of
changes towards different grades. Per target the conditioning is structural instead: the
runs towards grade j train a model of their own (a critic, an AAE or an IQL policy, with the
plant's own features), and a controller on a change i → j uses grade j's. A change never
logged (held out) still has a model when other changes towards its target were logged.

The artifact's directory holds ``model.json`` (kind, plant, features, the training config
with ``condition = "per-target"``, the targets) and one sub-directory ``target_<grade>`` per
target with that model's own files; the members' configs say ``condition = "none"``.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from hoflon_cli.errors import ArtifactError
from hoflon_cli.learn.features import (
    check_model_identity,
    library_versions,
    read_model_json,
    write_model_json,
)

__all__ = ["PerTargetModels", "member_directory", "is_per_target"]


def member_directory(directory: Path | str, grade: str) -> Path:
    """Where the model of target ``grade`` lives inside a per-target artifact."""
    return Path(directory) / f"target_{grade}"


def is_per_target(directory: Path | str, kind: str) -> bool:
    """Whether the ``kind`` model saved in ``directory`` is a set of per-target models."""
    config = read_model_json(directory, kind).get("config") or {}
    return config.get("condition") == "per-target"


class PerTargetModels:
    """Models of one kind keyed by target grade; :meth:`for_target` picks a change's.

    Args:
        kind: "critic", "aae" or "iql".
        plant: The plant id.
        models: Target grade -> fitted model (each with ``save(directory)`` and ``features``).
        config: The training config as a dict (``condition = "per-target"``).
        random_state: The training seed.
    """

    def __init__(
        self,
        kind: str,
        plant: str,
        models: Mapping[str, Any],
        config: dict[str, Any],
        random_state: int,
    ) -> None:
        if not models:
            raise ArtifactError(f"a per-target {kind} needs at least one target")
        self.kind = kind
        self.plant = plant
        self.models = dict(sorted(models.items()))
        self.config = config
        self.random_state = int(random_state)
        first = next(iter(self.models.values()))
        self.features = tuple(getattr(first, "features", ()) or ())

    @property
    def targets(self) -> tuple[str, ...]:
        """The target grades with a model, in grade-name order."""
        return tuple(self.models)

    def for_target(self, grade: str) -> Any:
        """The model of target ``grade``.

        Raises:
            ArtifactError: No logged run went to ``grade``.
        """
        if grade not in self.models:
            raise ArtifactError(
                f"the per-target {self.kind} has no model for target grade {grade} (its "
                f"dataset has no runs towards it; it has {', '.join(self.targets)})"
            )
        return self.models[grade]

    def save(self, directory: Path | str) -> list[Path]:
        """Every member in its ``target_<grade>`` folder, then ``model.json``."""
        directory = Path(directory)
        written: list[Path] = []
        for grade, model in self.models.items():
            written += list(model.save(member_directory(directory, grade)) or [])
        payload = {
            "kind": self.kind,
            "plant": self.plant,
            "features": list(self.features),
            "config": self.config,
            "random_state": self.random_state,
            "versions": library_versions(torch=self.kind == "aae"),
            "targets": list(self.targets),
        }
        written.append(write_model_json(directory, payload))
        return written

    @classmethod
    def load(
        cls,
        directory: Path | str,
        kind: str,
        loader: Callable[[Path], Any],
        *,
        plant: Any = None,
    ) -> PerTargetModels:
        """Read the members with ``loader`` (the kind's own loader, checks included).

        Raises:
            ArtifactError: A missing member, another plant, a malformed ``model.json``.
        """
        directory = Path(directory)
        meta = read_model_json(directory, kind)
        check_model_identity(meta, directory, plant=plant)
        targets = meta.get("targets")
        if not isinstance(targets, list) or not targets:
            raise ArtifactError(f"'{directory}/model.json' names no targets")
        models = {}
        for grade in targets:
            member = member_directory(directory, str(grade))
            if not (member / "model.json").is_file():
                raise ArtifactError(f"'{directory}' has no model of target {grade} ({member})")
            models[str(grade)] = loader(member)
        return cls(kind, meta["plant"], models, meta["config"], meta["random_state"])

    def __repr__(self) -> str:
        return f"PerTargetModels({self.kind}, targets={json.dumps(list(self.targets))})"
