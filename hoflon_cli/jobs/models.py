"""Which models a job uses, and loading them once: the lineage rule lives here.

The rule: a HOFLON controller's critic and AAE come from one dataset, and the dataset a rollout
or a shadow replay is compared with is the one its models were trained on. ``latest`` takes the
newest models that satisfy it; explicit versions must satisfy it too. Loading checks every
model belongs to the plant and has the features the plant defines.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hoflon_cli.errors import ArtifactError, StoreError
from hoflon_cli.plants.base import PlantSpec
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.store import Artifact, ArtifactStore

__all__ = [
    "ModelChoice",
    "NEEDED",
    "resolve_models",
    "load_critic_and_aae",
    "load_iql",
    "for_change",
]

NEEDED: dict[str, tuple[str, ...]] = {
    "hoflon": ("critic", "aae"),
    "iql": ("iql",),
    "pi": (),
    "oracle": (),
    "oracle-unconstrained": (),
}
"""The model kinds each strategy needs."""


@dataclass(frozen=True)
class ModelChoice:
    """Which artifacts a rollout uses (all verified, all of one plant and one dataset)."""

    dataset: Artifact
    critic: Artifact | None = None
    aae: Artifact | None = None
    iql: Artifact | None = None

    def ids(self) -> dict[str, str]:
        """Artifact ids by role, for the manifest."""
        named = {"dataset": self.dataset, "critic": self.critic, "aae": self.aae, "iql": self.iql}
        return {role: art.id for role, art in named.items() if art is not None}


def _dataset_of(artifact: Any) -> str | None:
    parents = [p for p in artifact.parents if "/dataset/" in p]
    return parents[0] if parents else None


def _newest_on(store: ArtifactStore, kind: str, plant_id: str, dataset_id: str) -> Any:
    candidates = [a for a in store.list(kind=kind, plant=plant_id) if _dataset_of(a) == dataset_id]
    if not candidates:
        # listings skip artifacts whose manifest cannot be read; name such a one rather than
        # telling the user to train a model that is there but unreadable
        broken = [
            r for r in store.verify(kind=kind, plant=plant_id) if not r.ok and ":" not in r.id
        ]
        if broken:
            raise ArtifactError(broken[-1].problem or f"{broken[-1].id} cannot be read")
        return None
    return store.resolve(f"v{max(a.version for a in candidates)}", kind=kind, plant=plant_id)


def _command(kind: str, spec: PlantSpec, dataset_id: str | None) -> str:
    dataset = f" --dataset {dataset_id}" if dataset_id else ""
    return f"hoflon train-{kind} --plant {spec.short}{dataset}"


def resolve_models(
    store: ArtifactStore,
    spec: PlantSpec,
    strategy: str,
    *,
    artifact: str = "latest",
    critic: str | None = None,
    aae: str | None = None,
    iql: str | None = None,
) -> ModelChoice:
    """Pick the artifacts of a strategy.

    ``artifact="latest"`` takes the newest model(s) of the strategy and, for HOFLON, the newest
    AAE trained on the same dataset as the newest critic. Any other ``artifact`` names a dataset
    (vN, tag or id): the newest models trained on it. ``critic``/``aae``/``iql`` pick explicit
    versions; all chosen models must share one dataset.

    Raises:
        StoreError: naming the command to run when something is missing or mismatched.
    """
    short = spec.short
    if store.latest("dataset", spec.id, verify=False) is None:
        raise StoreError(
            f"no dataset for {spec.id} yet; run: hoflon generate-data --plant {short} --runs 100"
        )
    dataset_id: str | None = None
    if artifact != "latest":
        dataset_id = store.resolve(artifact, kind="dataset", plant=spec.id).id
    explicit = {"critic": critic, "aae": aae, "iql": iql}
    needed = NEEDED[strategy]
    chosen: dict[str, Any] = {}
    for kind in needed:
        ref = explicit[kind]
        if ref is not None:
            chosen[kind] = store.resolve(ref, kind=kind, plant=spec.id)
    for kind in needed:
        if kind in chosen:
            continue
        anchor = dataset_id or next((_dataset_of(a) for a in chosen.values()), None)
        if anchor is None:
            newest = store.latest(kind, spec.id)
            if newest is None:
                raise StoreError(
                    f"no {kind} artifact for {spec.id} yet; run: {_command(kind, spec, None)}"
                )
            chosen[kind] = newest
            dataset_id = _dataset_of(newest)
        else:
            found = _newest_on(store, kind, spec.id, anchor)
            if found is None:
                raise StoreError(
                    f"no {kind} artifact trained on {anchor}; run: {_command(kind, spec, anchor)}"
                )
            chosen[kind] = found
            dataset_id = anchor
    origins = {kind: _dataset_of(art) for kind, art in chosen.items()}
    if len(set(origins.values())) > 1:
        detail = ", ".join(f"{chosen[k].id} on {d}" for k, d in origins.items())
        raise StoreError(f"the chosen models were trained on different datasets ({detail})")
    if origins:
        dataset_id = next(iter(origins.values()))
    if dataset_id is None:
        dataset = store.latest("dataset", spec.id)
    else:
        try:
            dataset = store.resolve(dataset_id, kind="dataset", plant=spec.id)
        except ArtifactError:  # it is there but corrupt or tampered with: say so
            raise
        except StoreError:
            raise StoreError(
                f"the dataset {dataset_id} the models were trained on is no longer in the store"
            ) from None
    return ModelChoice(dataset=dataset, **chosen)


def load_critic_and_aae(
    plant: PlantDefinition,
    models: ModelChoice,
    *,
    manifold_pass: str = "torch",
    select: bool = True,
) -> tuple[Any, Any]:
    """The frozen critic and AAE of ``models``, checked against the plant's features.

    ``manifold_pass`` is how the AAE will score (``[control] manifold_pass``): with "numpy" its
    torch weights are not read, and torch is not imported. Per-target models (method.md §5.5)
    come as the model of the plant's target grade; with ``select=False`` as the whole set (to
    pick with :func:`for_change` on each of several changes).

    Raises:
        ArtifactError: A model of another plant, with features the plant does not define, or
            per-target models without one for the plant's target.
    """
    from hoflon_cli.learn.aae import AdversarialAutoencoder
    from hoflon_cli.learn.critics import load_critic

    spec = _trained_on(plant.spec, models.critic, "critic")
    critic = _load(
        models.critic, "critic",
        lambda path: load_critic(path, plant=spec.id, features=spec.critic_features),
    )  # fmt: skip
    spec = _trained_on(plant.spec, models.aae, "aae")
    allowed = (tuple(spec.aae_features), tuple(spec.aae_features_with_integrators))

    def aae_of(path: Path) -> Any:
        aae = AdversarialAutoencoder.load(path, plant=spec.id, scoring=manifold_pass)
        if tuple(aae.features) not in allowed:
            raise ArtifactError(
                f"{models.aae.id} has features {list(aae.features)} unknown to {spec.id}"
            )
        return aae

    aae = _load(models.aae, "aae", aae_of)
    if select:
        return for_change(critic, plant), for_change(aae, plant)
    return critic, aae


def load_iql(plant: PlantDefinition, models: ModelChoice, *, select: bool = True) -> Any:
    """The frozen IQL policy model of ``models``, checked against the plant's state features
    (per-target models: as :func:`load_critic_and_aae`)."""
    from hoflon_cli.learn.iql import IQLPolicyModel

    spec = _trained_on(plant.spec, models.iql, "iql")
    model = _load(
        models.iql, "iql",
        lambda path: IQLPolicyModel.load(path, plant=spec.id, features=spec.state_features),
    )  # fmt: skip
    return for_change(model, plant) if select else model


def for_change(model: Any, plant: PlantDefinition) -> Any:
    """The model a controller on the plant's grade change uses: of per-target models (method.md
    §5.5), the one of its target grade; of a model relative to the target, that model with the
    target's inputs as its origin; any other model as it is.

    Raises:
        ArtifactError: Per-target models without one for the change's target.
    """
    from hoflon_cli.learn.per_target import PerTargetModels
    from hoflon_cli.learn.relative import is_relative, to_target

    per_target = isinstance(model, PerTargetModels)
    if not per_target and not is_relative(model):
        return model
    change = plant.transition or (plant.grades.default if plant.grades is not None else None)
    if change is None or plant.grades is None:
        what = "per-target models" if per_target else "models relative to the target"
        raise ArtifactError(f"{what} need a plant with grade changes, not {plant.id}")
    if per_target:
        return model.for_target(change.target)
    inputs = plant.grades.inputs[change.target]
    return to_target(model, dict(zip(plant.spec.action_names, inputs, strict=True)))


def _load(artifact: Artifact, kind: str, loader: Any) -> Any:
    """A model of ``artifact`` read by ``loader``, or its per-target set (each member by it)."""
    from hoflon_cli.learn.per_target import PerTargetModels, is_per_target

    if is_per_target(artifact.path, kind):
        return PerTargetModels.load(artifact.path, kind, loader)
    return loader(artifact.path)


def _trained_on(spec: PlantSpec, model: Artifact, kind: str) -> PlantSpec:
    """The spec whose features a model was trained on: the plant's, the plant's conditioned on
    the target (``condition = "target"``) or relative to it (``"deviation"``, method.md §5.5)."""
    from hoflon_cli.learn.features import read_model_json

    condition = (read_model_json(model.path, kind).get("config") or {}).get("condition")
    if condition == "target":
        return spec.conditioned()
    return spec.relative() if condition == "deviation" else spec
