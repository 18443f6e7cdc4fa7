"""Training recipes: nested dataclasses loaded from YAML (``training/*.yaml``).

Loading is strict: an unknown key, or a value of the wrong type, is a
:class:`~catpose.errors.ConfigError` naming its dotted path. ``--set a.b=value``
overrides (the value parsed as YAML) go through the same checks. The resolved config
is saved beside the checkpoints as ``config.yaml``.
"""

from __future__ import annotations

import dataclasses
import os
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from catpose.errors import ConfigError, CorruptFileError, MissingFileError
from catpose.losses import DeformLossWeights, RegisterLossWeights
from catpose.models.deform import DeformNetConfig
from catpose.models.registration import RegistrationConfig
from catpose.train.self_training import SelfTrainingConfig
from catpose.train.template_views import TemplateViewConfig

__all__ = [
    "DataConfig",
    "OptimConfig",
    "RenderConfig",
    "DeformStageConfig",
    "RegisterStageConfig",
    "TrainConfig",
    "load_config",
    "apply_overrides",
    "config_to_dict",
    "config_from_dict",
    "save_config",
    "stage_epochs",
]


@dataclass
class DataConfig:
    """Object crops.

    Attributes:
        num_points: Observed points per crop (N).
        min_pixels: Crops with fewer valid pixels are skipped.
        batch_size: *Global* batch size (split evenly over distributed ranks).
        categories: Train on these categories only (empty: all present).
        val_fraction: Frames held out for validation when no ``--val`` folder is given.
        val_max_items: Validation crops evaluated per epoch (at most).
        coarse_points: Coarse clouds are subsampled to at most this many points.
    """

    num_points: int = 1024
    min_pixels: int = 64
    batch_size: int = 8
    categories: list[str] = field(default_factory=list)
    val_fraction: float = 0.1
    val_max_items: int = 64
    coarse_points: int = 4096


@dataclass
class OptimConfig:
    """Adam with the learning rate halved every ``halve_every`` epochs.

    Attributes:
        lr: Initial learning rate.
        epochs: Epochs of the stage.
        halve_every: Epochs between halvings (0: constant).
        grad_clip: Max gradient norm (0: off).
        max_steps_per_epoch: Cap on steps per epoch (0: the whole epoch).
        max_bad_steps: Consecutive non-finite losses tolerated (skipped) before the run stops.
        checkpoint_every: Steps between mid-epoch ``last.ckpt`` saves (0: epoch ends only).
    """

    lr: float = 1e-4
    epochs: int = 50
    halve_every: int = 10
    grad_clip: float = 0.0
    max_steps_per_epoch: int = 0
    max_bad_steps: int = 20
    checkpoint_every: int = 50


@dataclass
class RenderConfig:
    """The differentiable renderer of the registration stage.

    Attributes:
        renderer: ``mitsuba`` (silhouette-correct), ``mitsuba-interior``,
            ``mitsuba-projective``, ``softras``, or ``none`` (the "no rendering" ablation:
            L_geo compares the whole posed mesh with the partial observation).
        spp: Samples per pixel (Mitsuba).
        window: Side of the square crop rendered per object (pixels).
        margin: Border around the observation kept in the crop (fraction).
    """

    renderer: str = "mitsuba"
    spp: int = 2
    window: int = 64
    margin: float = 0.2


@dataclass
class DeformStageConfig:
    """Stage 1: DeformNet against the coarse point clouds.

    Attributes:
        model: The network.
        optim: Optimiser schedule (paper: lr 1e-4).
        loss: Loss weights (paper: 3, 0.1, 0.01).
        template: ``mesh`` (Ours-M) or ``points`` (Ours-P: 2048 surface points, no mesh losses).
        surface_points: Points sampled on the deformed mesh for the Chamfer.
    """

    model: DeformNetConfig = field(default_factory=DeformNetConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    loss: DeformLossWeights = field(default_factory=DeformLossWeights)
    template: str = "mesh"
    surface_points: int = 2048


@dataclass
class RegisterStageConfig:
    """Stage 2: RegistrationNet with DeformNet frozen, supervised by rendering.

    Attributes:
        model: The network.
        optim: Optimiser schedule (paper: lr 2e-5).
        loss: Loss weights (paper: 10, 0.1).
        render: The renderer.
        mesh_points: Points sampled on the deformed mesh for registration (M).
        model_kind: ``correspondence`` (RegistrationNet, the method) or ``direct`` (the
            "no registration" ablation: a pose regressed from global features by
            :class:`~catpose.models.DirectPoseRegressor` on ``model.backbone``; no L_wcorr).
        template_views: Label-free correspondence supervision from rendered views of
            the deformed template (:mod:`catpose.train.template_views`; weight 0 is the
            paper's loss alone).
        self_training: Rounds after the template-view epochs that train on the real
            crops through render-verified pseudo-poses (:mod:`catpose.train.self_training`).
        select_by: What picks ``best.ckpt`` on the held-out crops, label-free: ``geo``
            (L_geo, the paper's objective) or ``consistency`` (the mean render-consistency
            score of the network's poses, the score inference reports).
    """

    model: RegistrationConfig = field(default_factory=RegistrationConfig)
    optim: OptimConfig = field(default_factory=lambda: OptimConfig(lr=2e-5))
    loss: RegisterLossWeights = field(default_factory=RegisterLossWeights)
    render: RenderConfig = field(default_factory=RenderConfig)
    mesh_points: int = 1024
    model_kind: str = "correspondence"
    template_views: TemplateViewConfig = field(default_factory=TemplateViewConfig)
    self_training: SelfTrainingConfig = field(default_factory=SelfTrainingConfig)
    select_by: str = "geo"


@dataclass
class TrainConfig:
    """A whole recipe.

    Attributes:
        name: Recipe name (reported).
        seed: Seed of everything random in training.
        threads: Torch/Dr.Jit threads per process (0: leave as configured).
        data: Crops.
        deform: Stage 1.
        register: Stage 2.
    """

    name: str = "custom"
    seed: int = 0
    threads: int = 0
    data: DataConfig = field(default_factory=DataConfig)
    deform: DeformStageConfig = field(default_factory=DeformStageConfig)
    register: RegisterStageConfig = field(default_factory=RegisterStageConfig)


# ---------------------------------------------------------------------- conversion
def _convert(value: Any, annotation: Any, where: str) -> Any:
    origin = typing.get_origin(annotation)
    if dataclasses.is_dataclass(annotation):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {type(value).__name__}")
        return config_from_dict(annotation, value, where)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(annotation)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _convert(value, option, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{where}: bad value {value!r}")
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        args = typing.get_args(annotation)
        if origin is list:
            items = [_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value)]
            return items
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(
            _convert(v, a, f"{where}[{i}]")
            for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{where}: unsupported config type {annotation!r}")  # pragma: no cover


def config_from_dict(cls: type, data: dict, where: str = "config"):
    """Build dataclass ``cls`` from a mapping; unknown keys and wrong types raise."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    # YAML keys may be None, numbers, ...
    unknown = sorted(k if isinstance(k, str) else repr(k) for k in set(data) - names)
    if unknown:
        raise ConfigError(
            f"{where}: unknown key{'s' if len(unknown) > 1 else ''} {', '.join(unknown)} "
            f"(known: {', '.join(sorted(names))})"
        )
    defaults = cls()
    values = {}
    for name in names:
        if name in data:
            values[name] = _convert(
                data[name], hints[name], f"{where}.{name}" if where != "config" else name
            )
        else:
            values[name] = getattr(defaults, name)
    return cls(**values)


def config_to_dict(config) -> dict:
    """A plain mapping (lists for tuples) of a config dataclass, YAML-ready."""

    def plain(value):
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items()}
        return value

    return plain(dataclasses.asdict(config))


def _validate(config: TrainConfig) -> TrainConfig:
    from catpose.render.crops import RENDERERS

    if config.register.model_kind not in ("correspondence", "direct"):
        raise ConfigError(
            f"register.model_kind must be correspondence or direct, got {config.register.model_kind!r}"
        )
    if config.deform.template not in ("mesh", "points"):
        raise ConfigError(f"deform.template must be mesh or points, got {config.deform.template!r}")
    if config.register.render.renderer not in (*RENDERERS, "none"):
        raise ConfigError(
            f"register.render.renderer must be one of {', '.join(RENDERERS)} or none, "
            f"got {config.register.render.renderer!r}"
        )
    for name, value in (
        ("data.batch_size", config.data.batch_size),
        ("data.num_points", config.data.num_points),
        ("deform.optim.epochs", config.deform.optim.epochs),
        ("register.optim.epochs", config.register.optim.epochs),
        ("register.mesh_points", config.register.mesh_points),
        ("deform.surface_points", config.deform.surface_points),
    ):
        if value < 1:
            raise ConfigError(f"{name} must be at least 1, got {value}")
    for name, value in (
        ("deform.optim.lr", config.deform.optim.lr),
        ("register.optim.lr", config.register.optim.lr),
    ):
        if not value > 0:
            raise ConfigError(f"{name} must be positive, got {value}")
    if config.data.num_points > config.deform.model.observed_points:
        raise ConfigError(
            f"data.num_points={config.data.num_points} exceeds deform.model.observed_points="
            f"{config.deform.model.observed_points}"
        )
    if config.data.num_points > config.register.model.observed_points:
        raise ConfigError("data.num_points exceeds register.model.observed_points")
    if config.register.mesh_points > config.register.model.mesh_points:
        raise ConfigError("register.mesh_points exceeds register.model.mesh_points")
    if config.register.select_by not in ("geo", "consistency"):
        raise ConfigError(
            f"register.select_by must be geo or consistency, got {config.register.select_by!r}"
        )
    self_training = config.register.self_training
    self_training.validate()
    if self_training.rounds and not (
        config.register.model_kind == "correspondence"
        and config.deform.template == "mesh"
        and config.register.template_views.weight > 0
    ):
        raise ConfigError(
            "register.self_training.rounds > 0 continues the template-view training: it needs "
            "register.model_kind=correspondence, deform.template=mesh and "
            "register.template_views.weight > 0"
        )
    if not 0 <= config.data.val_fraction < 1:
        raise ConfigError(f"data.val_fraction must be in [0, 1), got {config.data.val_fraction}")
    return config


def stage_epochs(config: TrainConfig, stage: str) -> int:
    """Epochs a stage (``deform`` or ``register``) trains in all: stage 2's own epochs,
    then its self-training rounds'."""
    if stage == "deform":
        return config.deform.optim.epochs
    st = config.register.self_training
    return config.register.optim.epochs + st.rounds * st.epochs


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply ``key.sub=value`` overrides (values parsed as YAML) to a raw mapping."""
    import yaml

    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set expects key=value, got {item!r}")
        key, text = item.split("=", 1)
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {key}: cannot parse {text!r} ({exc})") from None
        node = data
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set {key}: {part} is not a section")
        node[parts[-1]] = value
    return data


def load_config(path: str | os.PathLike | None, overrides: list[str] = ()) -> TrainConfig:
    """Load a recipe (None: the defaults) and apply ``--set`` overrides.

    Raises:
        MissingFileError, CorruptFileError: the file is missing or not YAML.
        ConfigError: unknown keys, wrong types, or inconsistent values.
    """
    import yaml

    data: dict = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise MissingFileError(path)
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except (yaml.YAMLError, UnicodeDecodeError, RecursionError) as exc:
            raise CorruptFileError(path, f"not valid YAML ({exc})") from None
        if not isinstance(data, dict):
            raise CorruptFileError(path, "a training recipe must be a YAML mapping")
    data = apply_overrides(data, list(overrides))
    return _validate(config_from_dict(TrainConfig, data))


def save_config(config: TrainConfig, path: str | os.PathLike) -> None:
    """Write the resolved config as YAML, atomically."""
    import yaml

    from catpose.io.atomic import atomic_write_text

    atomic_write_text(Path(path), yaml.safe_dump(config_to_dict(config), sort_keys=False))
