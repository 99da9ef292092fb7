"""Malformed keys and values of every input file kind: each an edit of a shipped file
(old text, new text) and the line the user sees."""

import shutil

from refusals import EXAMPLES, Case, copy_example, copy_study, edit


PROJECT_CASES = [  # (old, new, the line the user sees)
    ('free = [', 'fre = [',
     "kembla adjust: error: project.toml: [[camera]] #1: unknown field 'fre' (did you mean 'free'?)"),
    ('[datum]', '[datun]',
     'kembla adjust: error: project.toml: unknown table [datun] (did you mean [datum]?)'),
    ('[datum]', '[solver]\ntolerence = 1e-6\n\n[datum]',
     "kembla adjust: error: project.toml: [solver]: unknown field 'tolerence' (did you mean 'tolerance'?)"),
    ('[[camera]]', '[project]\nunits = "furlong"\n\n[[camera]]',
     "kembla adjust: error: project.toml: [project] field 'units': must be 'm', 'mm', 'cm' or 'km', got 'furlong'"),
    ('width_px = 2272', 'width_px = 2272.5',
     "kembla adjust: error: project.toml: [[camera]] #1 field 'width_px': must be a positive whole number (at most 1000000), got 2272.5"),
    ('height_px = 1704', 'height_px = -1704',
     "kembla adjust: error: project.toml: [[camera]] #1 field 'height_px': must be a positive whole number (at most 1000000), got -1704"),
    ('width_px = 2272', 'width_px = "2272"',
     "kembla adjust: error: project.toml: [[camera]] #1 field 'width_px': must be a positive whole number (at most 1000000), got '2272'"),
    ('c = 7.5', 'c = nan',
     "kembla adjust: error: project.toml: [[camera]] #1 field 'c': must be a finite number, got nan"),
    ('c = 7.5', 'c = true',
     "kembla adjust: error: project.toml: [[camera]] #1 field 'c': must be a finite number, got true"),
    ('c = 7.5', 'c = -7.5',
     "kembla adjust: error: project.toml: [[camera]] #1 field 'c': must be positive, got -7.5"),
    ('free = ["c", ', 'free = ["q", ',
     "kembla adjust: error: project.toml: [[camera]] #1 field 'free': unknown parameter 'q' (known: c, xp, yp, K1, K2, K3, P1, P2, B1, B2)"),
    ('c = 7.5', 'c = 7.5\nweighted = { B2 = -1e-5 }',
     "kembla adjust: error: project.toml: [[camera]] #1 field 'weighted.B2': must be positive, got -1e-05"),
    ('c = 7.5', 'c = 7.5\nweighted = { Q2 = 1e-5 }',
     "kembla adjust: error: project.toml: [[camera]] #1 field 'weighted.Q2': unknown parameter 'Q2' (known: c, xp, yp, K1, K2, K3, P1, P2, B1, B2)"),
    ('c = 7.5', 'c = 7.5\nweighted = { B1 = 1e-5 }',
     "kembla adjust: error: project.toml: [[camera]] #1 field 'weighted': 'B1' is also in 'free': a parameter is free or weighted"),
    ('c = 7.5', 'c = 7.5\nsensor_mm = [7.25, 5.44]',
     "kembla adjust: error: project.toml: [[camera]] #1 field 'sensor_mm': give 'pixel_pitch_mm' or 'sensor_mm', not both"),
    ('pixel_pitch_mm = 0.00319110329', 'pixel_pitch_mm = [0.0032, 0]',
     "kembla adjust: error: project.toml: [[camera]] #1 field 'pixel_pitch_mm': must be a positive number or [px, py], got [0.0032, 0]"),
    ('c = 7.5', 'c = 7.5\nper_image = 1',
     "kembla adjust: error: project.toml: [[camera]] #1 field 'per_image': must be true or false, got 1"),
    ('camera = "C4040Z"', 'camera = "C4040"',
     "kembla adjust: error: project.toml: [images] field 'camera': unknown camera 'C4040' (known: C4040Z)"),
    ('space = "corrected"', 'space = "corected"',
     "kembla adjust: error: project.toml: [observations] field 'space': must be 'image' or 'corrected', got 'corected'"),
    ('type = "control"', 'type = "fixed"',
     "kembla adjust: error: project.toml: [datum] field 'type': must be 'free', 'minimal', 'control' or 'image', got 'fixed'"),
    ('type = "control"', 'type = "control"\npoints = ["1", "2"]',
     "kembla adjust: error: project.toml: [datum] field 'points': inner constraints over points need type 'free', not 'control'"),
    ('type = "control"', 'type = "free"\npoints = ["2", "nope"]',
     "kembla adjust: error: project.toml: [datum] field 'points': point 'nope' is not observed"),
    ('type = "control"', 'type = "minimal"\nfixed = [["1", "XYW"]]',
     "kembla adjust: error: project.toml: [datum] field 'fixed': entries must be [point id, 'XYZ'], got ['1', 'XYW']"),
    ('fixed = true', 'fixed = true\nsigma = 0.001',
     "kembla adjust: error: project.toml: [control] field 'sigma': held control (fixed = true) takes no sigma"),
    ('[datum]', '[reliability]\nalpha = 0.7\n\n[datum]',
     "kembla adjust: error: project.toml: [reliability] field 'alpha': must lie between 0 and 0.5 (exclusive), got 0.7"),
    ('[datum]', '[reliability]\ntest = "none"\nreject = true\n\n[datum]',
     "kembla adjust: error: project.toml: [reliability] field 'reject': rejection needs a test ('baarda' or 'pope')"),
    ('[datum]', '[solver]\nmax_iterations = 2.5\n\n[datum]',
     "kembla adjust: error: project.toml: [solver] field 'max_iterations': must be a positive whole number, got 2.5"),
    ('[datum]', '[[distance]]\nfrom = "2"\nlength = 0.2\nsigma = 1e-4\n\n[datum]',
     "kembla adjust: error: project.toml: [[distance]] #1: field 'to' is missing"),
    ('[datum]', '[[distance]]\nfrom = "2"\nto = "97"\nlength = 0.2\nsigma = 0\n\n[datum]',
     "kembla adjust: error: project.toml: [[distance]] #1 field 'sigma': must be positive, got 0"),
    ('[datum]', '[[distance]]\nfrom = "2"\nto = "9999"\nlength = 0.2\nsigma = 1e-4\n\n[datum]',
     "kembla adjust: error: project.toml: [[distance]] #1 field 'to': point '9999' is not observed"),
    ('[output]', '[output]\ncovariance = "posterior"',
     "kembla adjust: error: project.toml: [output] field 'covariance': must be 'a_posteriori' or 'a_priori', got 'posterior'"),
    ('[output]', '[output]\njoint_points = ["2", "nope"]',
     "kembla adjust: error: project.toml: [output] field 'joint_points': point 'nope' is not observed"),
    ('[datum]', '[variance_components]\nby = "photo"\n\n[datum]',
     "kembla adjust: error: project.toml: [variance_components] field 'by': unknown grouping 'photo' (known: point, image, camera), got ['photo']"),
    ('[images]', '[[camera]]\nid = "C4040Z"\nwidth_px = 2272\nheight_px = 1704\npixel_pitch_mm = 0.0032\nc = 7.5\n\n[images]',
     "kembla adjust: error: project.toml: [[camera]] #2 field 'id': camera id 'C4040Z' is given twice: ids must be unique"),
    ('[datum]', '[exterior]\nfile = "eo.txt"\nangles = "opk"\n\n[datum]',
     "kembla adjust: error: project.toml: [exterior] field 'angles': must be 'omega_phi_kappa' or 'azimuth_tilt_kappa', got 'opk'"),
    ('[observations]', 'observations = 3\n[observation]',
     'kembla adjust: error: project.toml: unknown table [observation] (did you mean [observations]?)'),
]

DESIGN_CASES = [  # (old, new, the line the user sees)
    ('[[ring]]', '[[rings]]',
     'kembla design: error: s.toml: unknown table [rings] (did you mean [ring]?)'),
    ('xp = 0.02', 'xq = 0.02',
     "kembla design: error: s.toml: [camera]: unknown field 'xq' (did you mean 'xp'?)"),
    ('catalogue = "machine_vision_2mp"', 'catalogue = "machine_vision_3mp"',
     "kembla design: error: s.toml: [camera] field 'catalogue': unknown camera 'machine_vision_3mp' (known: wild_p32, jena_umk_10_1318, digital_24mp_24mm, digital_12mp_8mm, machine_vision_2mp)"),
    ('catalogue = "machine_vision_2mp"', 'catalogue = "machine_vision_2mp"\nc = 12.0',
     "kembla design: error: s.toml: [camera] field 'c': not used with 'catalogue' (the catalogue camera 'machine_vision_2mp' sets it)"),
    ('catalogue = "machine_vision_2mp"', 'c = 12.0\nwidth_px = 1600\nheight_px = 1200',
     "kembla design: error: s.toml: [camera]: field 'pixel_pitch_mm' is missing (give 'catalogue', or a digital camera's c, width_px, height_px, pixel_pitch_mm)"),
    ('units = "m"', 'units = "furlong"',
     "kembla design: error: s.toml: [design] field 'units': must be 'm', 'mm', 'cm' or 'km', got 'furlong'"),
    ('seed = 1', 'seed = 1.5',
     "kembla design: error: s.toml: [design] field 'seed': must be a whole number >= 0, got 1.5"),
    ('shape = "box"', 'shape = "sphere"',
     "kembla design: error: s.toml: [object] field 'shape': must be 'box', 'cylinder', 'plate', 'frame', 'terrain', 'wall', 'pole' or 'file', got 'sphere'"),
    ('extents = [1.0, 1.0, 1.0]', 'extents = [1.0, 1.0]',
     "kembla design: error: s.toml: [object] field 'extents': must be a list of 3 positive numbers, got [1.0, 1.0]"),
    ('extents = [1.0, 1.0, 1.0]', 'extents = [1.0, 1.0, 1.0]\nradius = 0.5',
     "kembla design: error: s.toml: [object] field 'radius': not used by shape 'box' (it takes extents, centre)"),
    ('spacing = 0.15\n', '',
     "kembla design: error: s.toml: [targets]: layout 'grid' needs field 'spacing'"),
    ('diameter = 0.012', 'diameter = 0',
     "kembla design: error: s.toml: [targets] field 'diameter': must be positive, got 0"),
    ('n = 8', 'n = 8.0',
     "kembla design: error: s.toml: [[ring]] #1 field 'n': must be a positive whole number (at most 10000), got 8.0"),
    ('axis = [0, 0, 1]', 'axis = [0, 0, 0]',
     "kembla design: error: s.toml: [[ring]] #1 field 'axis': must be a list of 3 numbers, not all zero, got [0, 0, 0]"),
    ('n = 8', 'n = 8\ncamera = "nikon"',
     "kembla design: error: s.toml: [[ring]] #1 field 'camera': unknown camera 'nikon' (known: machine_vision_2mp)"),
    ('convergence_deg = 100', 'convergence_deg = 180',
     "kembla design: error: s.toml: [[ring]] #1 field 'convergence_deg': must lie between 0.0 and 180.0 (exclusive), got 180"),
    ('max_incidence_deg = 75', 'max_incidence_deg = -75',
     "kembla design: error: s.toml: [visibility] field 'max_incidence_deg': must be positive, got -75"),
    ('datum = "free"', 'datum = "loose"',
     "kembla design: error: s.toml: [analysis] field 'datum': must be 'free', 'minimal' or 'control', got 'loose'"),
    ('self_calibration = ["c"', 'self_calibration = ["K4"',
     "kembla design: error: s.toml: [analysis] field 'self_calibration': unknown parameter 'K4' (known: c, xp, yp, K1, K2, K3, P1, P2, B1, B2)"),
    ('[visibility]', '[[station]]\nposition = [0, -5, 1]\nlook_at = [0, 0, 0.5]\natk_deg = [0, 0, 0]\n\n[visibility]',
     "kembla design: error: s.toml: [[station]] #1 field 'look_at': give only one of 'atk_deg', 'opk_deg' and 'look_at' (also given: 'atk_deg')"),
    ('[visibility]', '[[station]]\nposition = [0, -5, 1]\natk_deg = [0, 0, 0]\nkappa_deg = 90\n\n[visibility]',
     "kembla design: error: s.toml: [[station]] #1 field 'kappa_deg': is for look_at (atk_deg holds its own kappa)"),
    ('[visibility]', '[control]\npoints = ["1", "2", "3"]\n\n[visibility]',
     "kembla design: error: s.toml: [control]: field 'sigma' is missing (weighted control; or fixed = true)"),
    ('[visibility]', '[control]\npoints = ["1", "2", "99999"]\nsigma = 0.001\n\n[visibility]',
     "kembla design: error: s.toml: [control] field 'points': unknown target '99999'"),
    ('[visibility]', '[optimise]\nmeasure = "sigma"\n\n[visibility]',
     "kembla design: error: s.toml: [optimise] field 'measure': must be 'sigma_c_mm', 'worst_point_mm', 'lambda_max' or 'deformation_mm', got 'sigma'"),
    ('[visibility]', '[[marker]]\nid = 1\ncentre = [0, -0.5, 0.5]\nnormal = [0, 0, 2]\nsize = 0.2\n\n[visibility]',
     "kembla design: error: s.toml: [[marker]] #1 field 'normal': must not be parallel to 'up'"),
]

RENDER_CASES = [  # (old, new, the line the user sees)
    ('spp = 64', 'spp = 64.5',
     "kembla render: error: s.toml: [render] field 'spp': must be a positive whole number (at most 1000000), got 64.5"),
    ('spp = 64', 'sp = 64',
     "kembla render: error: s.toml: [render]: unknown field 'sp' (did you mean 'spp'?)"),
    ('spp = 64', 'spp = 64\ndark_reflectance = 1.5',
     "kembla render: error: s.toml: [render] field 'dark_reflectance': must lie between 0 and 1, got 1.5"),
    ('spp = 64', 'spp = 64\nflash_offset = [0.1, 0.2, 0.3]',
     "kembla render: error: s.toml: [render] field 'flash_offset': must be a list of 2 numbers, got [0.1, 0.2, 0.3]"),
    ('spp = 64', 'spp = 64\nvariant = "gpu"',
     "kembla render: error: s.toml: [render] field 'variant': must be 'cuda', 'llvm' or 'scalar', got 'gpu'"),
    ('spp = 64', 'spp = 64\nf_number = 2.8',
     "kembla render: error: s.toml: [render] field 'focus_distance': a lens with f_number > 0 needs a focus distance > 0"),
    ('[render.sensor]', '[render.sensors]',
     'kembla render: error: s.toml: unknown table [render.sensors] (did you mean [render.sensor]?)'),
    ('read_noise_e = 8', 'read_nose_e = 8',
     "kembla render: error: s.toml: [render.sensor]: unknown field 'read_nose_e' (did you mean 'read_noise_e'?)"),
    ('bits = 16', 'bits = 17',
     "kembla render: error: s.toml: [render.sensor] field 'bits': must be a whole number from 8 to 16, got 17"),
    ('bits = 16', 'bits = 16\ndemosaicing = "vng"',
     "kembla render: error: s.toml: [render.sensor] field 'demosaicing': needs 'bayer' (a colour filter mosaic)"),
    ('bits = 16', 'bits = 16\njpeg_quality = 75.0',
     "kembla render: error: s.toml: [render.sensor] field 'jpeg_quality': must be a whole number from 1 to 100, got 75.0"),
    ('full_well_e = 40000', 'full_well_e = inf',
     "kembla render: error: s.toml: [render.sensor] field 'full_well_e': must be a finite number, got inf"),
]

MEASURE_CASES = [  # (old, new, the line the user sees)
    ('[detection]', '[detecton]',
     'kembla measure: error: measure.toml: unknown table [detecton] (did you mean [detection]?)'),
    ('polarity = "dark"', 'polarity = "darkish"',
     "kembla measure: error: measure.toml: [detection] field 'polarity': must be 'bright', 'dark' or 'auto', got 'darkish'"),
    ('block = 101', 'block = 101.0',
     "kembla measure: error: measure.toml: [detection] field 'block': must be a whole number >= 3, got 101.0"),
    ('min_area = 30', 'min_area = 30000',
     "kembla measure: error: measure.toml: [detection] field 'max_area': must not be below min_area (30000), got 20000"),
    ('min_area = 30', 'min_area = 30\nmin_fill = 1.5',
     "kembla measure: error: measure.toml: [detection] field 'min_fill': must be above 0 and at most 1, got 1.5"),
    ('estimator = "ellipse"', 'estimator = "elipse"',
     "kembla measure: error: measure.toml: [centre] field 'estimator': must be one of centroid, squared, ellipse, lsm, got 'elipse'"),
    ('[centre]', '[centr]',
     'kembla measure: error: measure.toml: unknown table [centr] (did you mean [centre]?)'),
    ('estimator = "ellipse"', 'estimator = "ellipse"\nbackground = "flat_field"\nsigma_flor_px = 0.02',
     "kembla measure: error: measure.toml: [centre]: unknown field 'sigma_flor_px' (did you mean 'sigma_floor_px'?)"),
    ('source = "adjustment"', 'source = "adjustmnet"',
     "kembla measure: error: measure.toml: [identification] field 'source': must be 'design', 'coded', 'truth' or 'adjustment', got 'adjustmnet'"),
    ('source = "adjustment"', 'source = "design"',
     "kembla measure: error: measure.toml: [identification]: source 'design' needs field 'design'"),
    ('project = "project.toml"\n', '',
     "kembla measure: error: measure.toml: [identification]: source 'adjustment' needs field 'project'"),
    ('gate_px = 10', 'gate_px = 0',
     "kembla measure: error: measure.toml: [identification] field 'gate_px': must be positive, got 0"),
    ('file = "images.txt"', 'file = "images.txt"\nfolder = "images"',
     "kembla measure: error: measure.toml: [images] field 'folder': give 'file' or 'folder', not both"),
    ('file = "images.txt"', 'pattern = "*.jpg"',
     "kembla measure: error: measure.toml: [images]: give 'file' (id, path) or 'folder'"),
]

STUDY_CASES = [  # (old, new, the line the user sees)
    ('approximation_sigma = 0.003', 'aproximation_sigma = 0.003',
     "kembla study: error: s.toml: [study]: unknown field 'aproximation_sigma' (did you mean 'approximation_sigma'?)"),
    ('approximation_sigma = 0.003', 'approximation_sigma = -0.003',
     "kembla study: error: s.toml: [study] field 'approximation_sigma': must not be negative, got -0.003"),
    ('approximation_sigma = 0.003', 'attitude_sigma_deg = 90',
     "kembla study: error: s.toml: [study] field 'attitude_sigma_deg': must be at least 0 and below 90, got 90"),
    ('approximation_sigma = 0.003', 'draws = -1',
     "kembla study: error: s.toml: [study] field 'draws': must be a whole number >= 0, got -1"),
    ('approximation_sigma = 0.003', 'blunder_px = [2.0, 1.0]',
     "kembla study: error: s.toml: [study] field 'blunder_px': must be [smallest, largest] in px, 0 < smallest <= largest, got [2.0, 1.0]"),
    ('approximation_sigma = 0.003', 'inject_blunders = 1.5',
     "kembla study: error: s.toml: [study] field 'inject_blunders': must be a whole number >= 0, got 1.5"),
    ('[measure.centre]', '[measure.center]',
     'kembla study: error: s.toml: unknown table [measure.center] (did you mean [measure.centre]?)'),
    ('gate_px = 12.0', 'gate_px = 12.0\nsource = "design"',
     "kembla study: error: s.toml: [measure.identification]: unknown field 'source' (known: gate_px, search_px)"),
    ('gate_px = 12.0', 'gate_px = -12.0',
     "kembla study: error: s.toml: [measure.identification] field 'gate_px': must be positive, got -12.0"),
    ('estimator = "centroid"', 'estimator = "centriod"',
     "kembla study: error: s.toml: [measure.centre] field 'estimator': must be one of centroid, squared, ellipse, lsm, got 'centriod'"),
]


def _project(d):
    copy_example(d)
    return "project.toml"


def _study(d):
    copy_study(d)
    return "s.toml"


def _measure(d):
    for name in ("measure.toml", "project.toml", "images.txt"):
        shutil.copy(EXAMPLES / "dbat-camcal" / name, d / name)
    return "measure.toml"


def _shown(text: str) -> str:
    return " ⏎ ".join(ln for ln in text.strip().splitlines() if ln.strip()) or "(nothing)"


def _case(command, what, files, old, new, seen):
    def prepare(d):
        name = files(d)
        edit(d / name, old, new)
        return [command, name, "--out", "out"]
    return Case(f"{what}: `{_shown(old)}` written `{_shown(new)}`", command, prepare, seen)


KINDS = [("adjust", "project file", _project, PROJECT_CASES), ("design", "design file", _study, DESIGN_CASES),
         ("render", "[render] of a study file", _study, RENDER_CASES),
         ("measure", "measure file", _measure, MEASURE_CASES), ("study", "study file", _study, STUDY_CASES)]

CASES = [_case(command, what, files, *row) for command, what, files, rows in KINDS for row in rows]


def _flat_field_with_bright_targets(d):
    name = _measure(d)
    edit(d / name, 'polarity = "dark"', 'polarity = "bright"')
    edit(d / name, 'estimator = "ellipse"', 'estimator = "ellipse"\nbackground = "flat_field"')
    return ["measure", name, "--out", "out"]


CASES.append(Case("measure file: a flat-field background with bright targets", "measure",
                  _flat_field_with_bright_targets, "kembla measure: error: measure.toml: [centre] field 'background': 'flat_field' is for dark targets on a lit surface (polarity 'dark')"))
