"""The public API of kembla (docs/api.md): the names a script needs, re-exported from
the packages that define them. Everything else is internal and may change.

Networks and their adjustment (``kembla.adjust``):

- :class:`Camera`, :class:`CameraSetup`, :class:`Network`, :class:`State`,
  :class:`DatumSpec`, :class:`SolverOptions`, ``IO_NAMES``: the data model;
  :func:`camera_of_model` and ``CAMERA_MODELS`` (the camera-model family), :func:`convert_camera`
  (one model fitted to another), :func:`read_opencv_yaml` / :func:`write_opencv_yaml`,
  :func:`write_colmap_text` / :func:`read_colmap_text`, :func:`compare_models`;
- :func:`look_at`: a rotation R_cam_world from a station and a point it looks at;
- :func:`approximate_values`: approximations by resection and intersection;
- :func:`run_adjustment` with :class:`ReliabilityOptions` and
  :class:`VarianceComponentOptions`, giving an :class:`AdjustmentResult` (its
  ``covariance`` already scaled, ``precision``, ``residuals``, ``reliability``);
- project files: :func:`load_project`, :func:`adjust_project`, :func:`write_project`;
  the files of ``kembla adjust``: :func:`build_results`, :func:`write_results`.

Aerial triangulation (``kembla.adjust.aerial``, docs/aerial.md):

- :func:`network_models` (a network's stereo models by relative orientation, strip by
  strip), :class:`PointSet`, :class:`Control` (control with unobserved components);
- :func:`pat_m7`, :func:`pat_m43` (independent models), :func:`strip_adjustment`
  (polynomial strips), each giving a :class:`BlockSolution`; :func:`refine_image_points`
  (refraction and earth curvature).

Space photography (docs/space.md, docs/geocentric-frame.md):

- :class:`ControlFrame` (control in latitude, longitude and height or in a map
  projection, to the geocentric frame and back with its covariance),
  :func:`rounding_variance` (Δ²/12);
- :func:`special_solution` (Ali & Brandenberger's second method: the pass points the
  only unknowns, one iteration or iterated), giving a :class:`SpecialSolution`; a
  smooth orbit is a :class:`Network`'s ``orbit_*`` fields (``adjust.orbit_model``).

Deformation monitoring (docs/deformation.md):

- :class:`Epoch` and :func:`epoch_from_result` (an adjustment's points with their
  cofactors), :func:`congruency_test` (the global congruency test, datum independent),
  :func:`localise` (the points that moved, with their displacements and tests),
  :func:`s_transform` (Baarda's S-transformation onto chosen datum points),
  :func:`minimum_detectable_deformation` (Marshall eq. 6.33) and :func:`noncentrality`;
  deformation models :class:`RigidMotion`, :class:`BeamBending`, :class:`BulgeField`.

Design and study:

- :func:`load_design`, :func:`analyse_design` (the pre-analysis of ``kembla design``),
  :func:`design_network` with :class:`TargetObservations` (a design's network with any
  observations of its targets);
- :func:`run_study` (``kembla study``); :func:`shipped_path` (the shipped studies and
  examples).
"""

from __future__ import annotations

from kembla.adjust.aerial.image_refinement import refine_image_points
from kembla.adjust.aerial.independent_models import pat_m7, pat_m43
from kembla.adjust.aerial.network_models import network_models
from kembla.adjust.aerial.point_sets import PointSet
from kembla.adjust.aerial.polynomial_strips import strip_adjustment
from kembla.adjust.aerial.transformation_block import BlockSolution, Control
from kembla.adjust.bundle import SolverOptions
from kembla.adjust.camera import IO_NAMES, Camera, camera_of_model
from kembla.adjust.camera_conversion import convert as convert_camera
from kembla.adjust.camera_models import MODELS as CAMERA_MODELS
from kembla.adjust.colmap_text import read_colmap_text, write_colmap_text
from kembla.adjust.model_selection import compare_models
from kembla.adjust.opencv_yaml import read_opencv_yaml, write_opencv_yaml
from kembla.adjust.congruency import Epoch, congruency_test, epoch_from_result, localise
from kembla.adjust.datum import DatumSpec
from kembla.adjust.deformation_models import BeamBending, BulgeField, RigidMotion
from kembla.adjust.design.design_file import load_design
from kembla.adjust.design.design_network import TargetObservations, design_network
from kembla.adjust.design.preanalysis import analyse as analyse_design
from kembla.adjust.network import CameraSetup, Network, State
from kembla.adjust.project_file import load_project
from kembla.adjust.project_writer import write_project
from kembla.adjust.results_files import build_results, write_results
from kembla.adjust.run import (AdjustmentResult, ReliabilityOptions, VarianceComponentOptions, adjust_project,
                               approximate_values, run_adjustment)
from kembla.adjust.geocentric import ControlFrame, rounding_variance
from kembla.adjust.s_transform import s_transform
from kembla.adjust.sensitivity import minimum_detectable_deformation, noncentrality
from kembla.adjust.simulate import look_at
from kembla.adjust.special_solution import SpecialSolution, special_solution
from kembla.shipped import shipped_path


def run_study(study_path, out, *, draws: int | None = None, report: bool = True, say=None) -> dict:
    """``kembla study STUDY.toml --out OUT`` from Python: render (cached), measure,
    adjust, compare with truth; ``draws`` Monte Carlo draws on a local Dask cluster;
    ``report`` writes ``OUT/report.html``; ``say`` a callable for progress lines.
    Returns the summary written to ``OUT/summary.json`` (docs/study.md)."""
    from kembla.experiments.study import run_study as run
    return run(study_path, out, draws, say=say or (lambda *a: None), report=report)


__all__ = ["BlockSolution", "Control", "PointSet", "network_models", "pat_m7", "pat_m43", "refine_image_points",
           "strip_adjustment", "BeamBending", "BulgeField", "Epoch", "RigidMotion", "congruency_test",
           "epoch_from_result", "localise", "minimum_detectable_deformation", "noncentrality", "s_transform",
           "ControlFrame", "SpecialSolution", "rounding_variance", "special_solution",
           "AdjustmentResult", "CAMERA_MODELS", "Camera", "CameraSetup", "DatumSpec", "IO_NAMES", "Network",
           "ReliabilityOptions", "camera_of_model", "compare_models", "convert_camera", "read_colmap_text",
           "read_opencv_yaml", "write_colmap_text", "write_opencv_yaml",
           "SolverOptions", "State", "TargetObservations", "VarianceComponentOptions", "adjust_project",
           "analyse_design", "approximate_values", "build_results", "design_network", "load_design", "load_project",
           "look_at", "run_adjustment", "run_study", "shipped_path", "write_project", "write_results"]
