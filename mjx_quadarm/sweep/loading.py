"""What a sweep reads from disk, once, where its run starts (``commands.sweep``, ``commands.tune``,
``engine.sweep``): ``sweep.gains`` (a gains TOML for the ``tuned`` rows), ``sweep.sysid`` (a quadarm
sysid folder, checked against the sweep's Monte-Carlo vehicles), an experiment's own ``gains`` and the plant's own files
(``PlantConfig.load``: the mjcf plant's model, compiled and checked). ``spec.parse`` reads none of
them: a spec is data until a run starts.

Errors are ``SpecError`` naming the field (exit 2), raised before anything is written.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from mjx_quadarm.control.gains_file import read_gains
from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.sweep.spec import SweepSpec
from mjx_quadarm.sysid.pipeline import IdentifiedModels, load_models


def load_inputs(spec: SweepSpec) -> SweepSpec:
    """``spec`` with its files read (``spec.loaded``); a spec already loaded is returned as it is."""
    if spec.loaded:
        return spec
    tuned_gains = spec.tuned_gains
    if spec.gains_path is not None:
        try:
            tuned_gains, _ = read_gains(spec.gains_path, "sweep.gains")
        except ValueError as e:
            raise SpecError(str(e)) from None
    own = []
    for e in spec.experiments:
        if e.gains_path is not None:
            try:
                own.append((e.name, read_gains(e.gains_path, f"experiment.{e.name}.gains")[0]))
            except ValueError as err:
                raise SpecError(str(err)) from None
    models = _sysid_models(spec) if spec.sysid_path is not None else None
    try:
        config = spec.plant_config.load()
    except ValueError as e:
        raise SpecError(str(e)) from None
    return replace(spec, tuned_gains=tuned_gains, experiment_gains=tuple(own), sysid_models=models,
                   plant_config=config, loaded=True)


def _sysid_models(spec: SweepSpec) -> IdentifiedModels:
    """``sweep.sysid``: the identified models, checked against the sweep's Monte-Carlo vehicles."""
    folder = spec.sysid_path
    try:
        models = load_models(folder)
    except ValueError as e:
        raise SpecError(str(e).replace("sysid:", "sweep.sysid:", 1)) from None
    base_seed, pert = spec.base_seed, spec.perturbation
    if models.base_seed != base_seed or not np.allclose(models.perturbation, tuple(pert)):
        raise SpecError(f"sweep.sysid: {folder} identified the vehicles of base seed {models.base_seed} and "
                        f"perturbation {models.perturbation}; this sweep draws base seed {base_seed}, {tuple(pert)}")
    have = {s for s, _ in models.factors}
    for e in (e for e in spec.experiments if e.model != "nominal"):
        missing = sorted(set(e.seeds) - have)
        if missing:
            raise SpecError(f"experiment.{e.name}.seeds: seed {missing[0]} was not identified in {folder} "
                            f"(it has {sorted(have)})")
        for seed in e.seeds:
            try:
                models.model_factors(seed, e.model)
            except ValueError as err:
                raise SpecError(f"experiment.{e.name}.model: {err}") from None
    return models
