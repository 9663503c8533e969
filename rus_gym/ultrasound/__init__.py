"""rus_gym.ultrasound — the B-mode simulator (probe geometries, ray march, speckle, PSF, scan conversion)
and image metrics.

Input contract: a sequence of :class:`~rus_gym.anatomy.volume.LabelVolume` in the body frame, finest first
(a sample takes the label of the first volume containing it, air outside all), plus the shared tissue table.

>>> from rus_gym.ultrasound import phased_probe, Simulator, element_gaps, coupling_from_gaps
>>> probe = phased_probe()                                          # doctest: +SKIP
>>> sim = Simulator(subject.volumes_for("cardiac"), probe, seed=0)  # doctest: +SKIP
>>> c = coupling_from_gaps(element_gaps(subject.heightmap, T_body_probe, probe))  # doctest: +SKIP
>>> frame = sim.render(T_body_probe, coupling=c, force=2.5, t=0.0)  # doctest: +SKIP
>>> frame.bmode, frame.beam, frame.labels, frame.coupling, frame.visible  # doctest: +SKIP

Modules: :mod:`.probes` (geometries and scan conversion), :mod:`.simulator` (the model, see its docstring),
:mod:`.metrics` (Tang's Eq. 14 observation region, SNR/CNR, visibility, confidence), :mod:`.phantoms`
(synthetic test volumes), ``python -m rus_gym.ultrasound render|sweep`` (CLI), :mod:`.bench`.
"""

from rus_gym.ultrasound.probes import (
    PROBES,
    ProbeGeometry,
    convex_probe,
    linear_probe,
    make_probe,
    phased_probe,
)
from rus_gym.ultrasound.simulator import (
    COUPLING_GAP,
    Frame,
    MotionFn,
    Simulator,
    coupling_from_gaps,
    element_gaps,
)

__all__ = [
    "COUPLING_GAP",
    "PROBES",
    "Frame",
    "MotionFn",
    "ProbeGeometry",
    "Simulator",
    "convex_probe",
    "coupling_from_gaps",
    "element_gaps",
    "linear_probe",
    "make_probe",
    "phased_probe",
]
