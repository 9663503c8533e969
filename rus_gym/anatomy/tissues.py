"""The one tissue table of rus_gym: label ↔ name ↔ acoustic properties, each row with its source.

Label volumes of every subject use these labels; the ultrasound simulator reads the same table. The data
live in ``tissues.csv`` beside this module. Columns:

* ``speed_of_sound_m_s`` c and ``density_kg_m3`` ρ (IT'IS tissue database v4.1 where a tissue exists
  there); the acoustic impedance is derived, ``Z = ρ c`` (Rayl), so it cannot disagree with them;
* ``attenuation_db_cm_mhz`` α, the power-law attenuation at 1 MHz (two-way loss ``10^(−2 α f d / 10)``);
* ``scatter_mu0, scatter_mu1, scatter_sigma``: Bürger et al. 2013's scatterer model — a scatterer exists
  where a uniform random value exceeds ``mu0`` (density), with amplitude drawn N(``mu1``, ``sigma``).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rus_gym.errors import UnknownNameError

TABLE_PATH = Path(__file__).with_name("tissues.csv")
N_LABELS = 256
FOREARM_EXTENSORS = ("extensor_carpi_ulnaris", "extensor_digiti_minimi", "extensor_digitorum",
                     "extensor_carpi_radialis_brevis")
"""The four forearm extensors of ARUS's Table II, one label each (the forearm's other muscle is ``muscle``)."""
SKELETAL_MUSCLES = ("muscle", *FOREARM_EXTENSORS)
"""The table's skeletal-muscle tissues (myocardium, heart muscle, is not one of them)."""


@dataclass(frozen=True)
class Tissue:
    label: int
    name: str
    speed_of_sound: float  # m/s
    density: float  # kg/m³
    attenuation_db_cm_mhz: float
    scatter_mu0: float
    scatter_mu1: float
    scatter_sigma: float
    source: str

    @property
    def impedance(self) -> float:
        """Acoustic impedance Z = ρ c in Rayl (kg m⁻² s⁻¹)."""
        return self.density * self.speed_of_sound


class TissueTable:
    """All tissues, by label and by name, plus dense per-label arrays (length 256) for vectorised look-up."""

    def __init__(self, tissues: list[Tissue]):
        self.tissues = {t.label: t for t in tissues}
        self.by_name = {t.name: t for t in tissues}
        if len(self.tissues) != len(tissues) or len(self.by_name) != len(tissues):
            raise ValueError("tissue table has duplicate labels or names")
        def dense(attr: str, fill: float) -> NDArray[np.float64]:
            a = np.full(N_LABELS, fill, dtype=np.float64)
            for t in tissues:
                a[t.label] = getattr(t, attr)
            return a
        # Unknown labels are treated as generic soft tissue so that a stray value cannot crash a render;
        # volumes are validated against `known` when they are built or imported.
        soft = self.by_name["soft_tissue"]
        self.known = np.zeros(N_LABELS, dtype=bool)
        self.known[list(self.tissues)] = True
        self.speed_of_sound = dense("speed_of_sound", soft.speed_of_sound)
        self.density = dense("density", soft.density)
        self.impedance = self.speed_of_sound * self.density
        self.attenuation_db_cm_mhz = dense("attenuation_db_cm_mhz", soft.attenuation_db_cm_mhz)
        self.scatter_mu0 = dense("scatter_mu0", soft.scatter_mu0)
        self.scatter_mu1 = dense("scatter_mu1", soft.scatter_mu1)
        self.scatter_sigma = dense("scatter_sigma", soft.scatter_sigma)

    def label(self, name: str) -> int:
        """Label of the tissue called ``name``; unknown names raise with the closest valid ones."""
        try:
            return self.by_name[name].label
        except KeyError:
            raise UnknownNameError("tissue", name, self.by_name) from None

    def name(self, label: int) -> str:
        try:
            return self.tissues[int(label)].name
        except KeyError:
            raise UnknownNameError("label", label, [str(k) for k in self.tissues]) from None

    def __contains__(self, name: object) -> bool:
        return name in self.by_name

    def __len__(self) -> int:
        return len(self.tissues)


@lru_cache(maxsize=1)
def tissue_table() -> TissueTable:
    """The shared tissue table (parsed once per process)."""
    rows = []
    with TABLE_PATH.open(newline="", encoding="utf-8") as f:
        for r in csv.DictReader(f):
            rows.append(Tissue(
                label=int(r["label"]), name=r["name"],
                speed_of_sound=float(r["speed_of_sound_m_s"]), density=float(r["density_kg_m3"]),
                attenuation_db_cm_mhz=float(r["attenuation_db_cm_mhz"]),
                scatter_mu0=float(r["scatter_mu0"]), scatter_mu1=float(r["scatter_mu1"]),
                scatter_sigma=float(r["scatter_sigma"]), source=r["source"],
            ))
    return TissueTable(rows)


def label(name: str) -> int:
    """Shorthand: ``label("liver") == 10``."""
    return tissue_table().label(name)
