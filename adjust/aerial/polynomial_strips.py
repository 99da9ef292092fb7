"""Block adjustment of strips by polynomials (Faig 1976 ch. 5, §6.3.2).

The models of each line of flight are connected into a strip (``strip_formation``,
Schut's method), and every strip is carried to the ground by its own polynomial: the
U.S. Coast and Geodetic Survey's (x cubic, y quadratic, z cubic with the slope terms,
§5.2 eq. 1, 9-11) or Schut's conformal planimetric and height polynomials of chosen
degrees (§6.3.2 eq. 7, 9). The strips' polynomials are fitted to the control and to each
other at their tie points in one least-squares adjustment (``transformation_block``):
the simultaneous form of the block adjustment that Schut's program reaches strip by
strip. The check points' coordinates come from the fitted strips. The predicted
precision is the adjustment's own covariance with the strips' points uncorrelated;
the errors a strip accumulates along its length are what the polynomials model, not
what the covariance describes.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from .point_sets import PointSet
from .similarity import Similarity7
from .strip_formation import connect_models
from .strip_polynomials import SchutPolynomial, USCGSPolynomial, preliminary_frame
from .transformation_block import BlockSolution, Control, adjust_block

FORMS = ("uscgs", "schut")


def strips_of(models: list[PointSet]) -> list[PointSet]:
    """The models grouped by their ``strip`` (in the order given, which must be the
    order of flight) and connected into strips."""
    order = list(dict.fromkeys(m.strip for m in models))
    return [connect_models([m for m in models if m.strip == s], s) for s in order]


def polynomial(form: str, frame, planimetric_degree: int = 2, height_degree: int = 2):
    if form == "uscgs":
        return USCGSPolynomial(frame)
    if form == "schut":
        return SchutPolynomial(frame, planimetric_degree, height_degree)
    raise InputError(f"polynomial form {form!r}: expected one of {', '.join(FORMS)}")


def strip_adjustment(models: list[PointSet], control: Control, form: str = "uscgs", planimetric_degree: int = 2,
                     height_degree: int = 2, approximations: dict | None = None) -> BlockSolution:
    """Strips formed from ``models``, then adjusted by polynomials to the control and
    to each other (module doc). Each polynomial works in a preliminary frame (Faig §5.2
    eq. 22-30): the strip's axis of flight and its similarity to the ground from a block
    adjustment of the strips by similarities, so that the polynomial's terms are the
    deformation of the strip only (neither form has a height-scale term)."""
    return adjust_strips(strips_of(models), control, form, planimetric_degree, height_degree, approximations)


def adjust_strips(strips: list[PointSet], control: Control, form: str = "uscgs", planimetric_degree: int = 2,
                  height_degree: int = 2, approximations: dict | None = None) -> BlockSolution:
    """The polynomial block adjustment of strips already formed (``strip_adjustment``)."""
    similar = adjust_block(strips, [Similarity7(s.xyz.mean(axis=0)) for s in strips], control, approximations,
                           covariance=False)
    where = {str(p): k for k, p in enumerate(similar.point_ids)}
    transforms = []
    for s in strips:   # the strips of the block: few
        ground = similar.xyz[[where[str(p)] for p in s.point_ids]]
        transforms.append(polynomial(form, preliminary_frame(s, list(s.point_ids), ground), planimetric_degree,
                                     height_degree))
    return adjust_block(strips, transforms, control, thetas=[np.zeros(T.n_parameters) for T in transforms])
