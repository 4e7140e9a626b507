"""The whole flow, in order: spec -> model -> discretize -> design ->
quantize -> certify (-> emit -> check, which take this result).

Each stage is a pure function of the previous results; nothing reaches back.
"""
from __future__ import annotations

from dataclasses import dataclass

from pathlib import Path
from typing import Optional

from . import certify as _certify
from . import design as _design
from . import discretize as _discretize
from . import model as _model
from . import quantize as _quantize
from . import regions as _regions
from . import spec as _spec
from .certify import Certificate
from .design import Design
from .discretize import SampledModel
from .model import SwitchedModel
from .quantize import Quantized


@dataclass(frozen=True)
class PipelineResult:
    """Everything emit and check need.

    spec_hash : str, sha256 hex of the design file bytes (goes into the
        generated header instead of a timestamp).
    spec_name : str, the design file's base name (sanitized on emit).
    prefix : str, C identifier prefix (validated).
    model, sampled, design, quantized, certificate : the stage results.
    adc : ``spec.SensorAdc`` or None, the sensor's ADC (``[sensor.adc]``:
        only the header's counts conversion uses it).
    """

    spec_hash: str
    spec_name: str
    prefix: str
    model: SwitchedModel
    sampled: SampledModel
    design: Design
    quantized: Quantized
    certificate: Certificate
    adc: Optional[_spec.SensorAdc] = None


def design_stage(spec: _spec.Spec):
    """spec -> model -> discretize -> design with every ``[design]`` and
    ``[region]`` setting of ``spec`` (the "h2" noise levels included): the
    one place that maps the design file onto :func:`design.design`.
    Returns ``(model, sampled, design)``; DesignError as the stages raise."""
    model = _model.build(spec)
    sampled = _discretize.discretize(model)
    region = _regions.region_from_dict(spec.region.model_dump())
    d = spec.design
    des = _design.design(sampled, region, method=d.method, objective=d.objective,
                         margin=d.margin, solver=d.solver, process_noise=d.process_noise,
                         sensor_noise=d.sensor_noise, h2_aggregate=d.h2_aggregate)
    return model, sampled, des


def run(spec: _spec.Spec, spec_hash: str, spec_name: str = "spec") -> PipelineResult:
    """spec -> model -> discretize -> design -> quantize -> certify."""
    model, sampled, des = design_stage(spec)
    heater_bits = [h.frac_bits for h in spec.thermal.heaters] if spec.thermal else \
        [s.frac_bits for s in spec.statespace.inputs]
    q = _quantize.quantize(sampled, des, spec.fixed_point, heater_bits)
    cert = _certify.certify(q, des.P, model.mode_names, _quantize.input_box(model))
    return PipelineResult(spec_hash=spec_hash, spec_name=spec_name, prefix=spec.c.prefix,
                          model=model, sampled=sampled, design=des, quantized=q, certificate=cert,
                          adc=spec.sensor.adc)


def build(path: str | Path, **fixed_point) -> PipelineResult:
    """Load a design file and run the pipeline. ``fixed_point`` keyword
    overrides (e.g. ``coef_bits=16``) replace ``[fixed_point]`` entries; the
    hash then covers them too."""
    spec, h = _spec.load(path)
    if fixed_point:
        import hashlib

        fp = spec.fixed_point.model_copy(update=fixed_point)
        fp = _spec.FixedPoint.model_validate(fp.model_dump())
        spec = spec.model_copy(update={"fixed_point": fp})
        h = hashlib.sha256((h + repr(sorted(fixed_point.items()))).encode()).hexdigest()
    return run(spec, h, Path(path).name)
