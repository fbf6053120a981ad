"""Calibration loaders: good files of each format round-trip; bad files raise CalibrationError."""

import cv2
import numpy as np
import pytest

from evproc.calib import load_camchain, load_camera
from evproc.errors import CalibrationError

CAMCHAIN = """cam0:
  camera_model: pinhole
  intrinsics: [400.0, 401.0, 320.5, 240.5]
  distortion_model: radtan
  distortion_coeffs: [-0.2, 0.05, 0.001, -0.0005]
  resolution: [640, 480]
  rostopic: /cam0/events
cam1:
  T_cn_cnm1:
  - [1.0, 0.0, 0.0, -0.3]
  - [0.0, 1.0, 0.0, 0.0]
  - [0.0, 0.0, 1.0, 0.0]
  - [0.0, 0.0, 0.0, 1.0]
  camera_model: pinhole
  intrinsics: [300.0, 300.0, 320.0, 240.0]
  distortion_model: equidistant
  distortion_coeffs: [0.01, -0.002, 0.0003, -0.00004]
  resolution: [640, 480]
  rostopic: /cam1/events
"""

OCAM = """#polynomial coefficients for the DIRECT mapping function (ocam_model.ss in MATLAB). These are used by cam2world

5 -2.716972e+02 0.000000e+00 1.840940e-03 -2.741744e-06 8.024838e-10

#polynomial coefficients for the inverse mapping function (ocam_model.invpol in MATLAB). These are used by world2cam

5 400.1 250.2 -10.3 5.4 1.2

#center: "row" and "column", starting from 0 (C convention)

240.5 320.25

#affine parameters "c", "d", "e"

1.001407 -0.000818 0.000221

#image size: "height" and "width"

480 640
"""


def test_kalibr_camchain(tmp_path):
    p = tmp_path / "camchain.yaml"
    p.write_text(CAMCHAIN)
    chain = load_camchain(p)
    cam0, T0 = chain["cam0"]
    cam1, T1 = chain["cam1"]
    assert cam0.model == "pinhole-radtan" and T0 is None
    np.testing.assert_array_equal(np.asarray(cam0.params), [400, 401, 320.5, 240.5, -0.2, 0.05, 0.001, -0.0005, 0])
    assert cam1.model == "pinhole-equi" and T1[0, 3] == -0.3
    assert load_camera(p, expect_width=640, expect_height=480).model == "pinhole-radtan"
    with pytest.raises(CalibrationError, match="640x480 px but the recording is 1280x720"):
        load_camera(p, expect_width=1280, expect_height=720)


@pytest.mark.parametrize(
    "edit, match",
    [
        (("  resolution: [640, 480]\n  rostopic: /cam0", "  rostopic: /cam0"), "resolution is missing"),
        (("distortion_model: radtan", "distortion_model: fov"), "distortion_model"),
        (("[-0.2, 0.05, 0.001, -0.0005]", "[-0.2, 0.05]"), "distortion_coeffs"),
        (("[1.0, 0.0, 0.0, -0.3]", "[2.0, 0.0, 0.0, -0.3]"), "orthonormal"),
    ],
)
def test_kalibr_bad(tmp_path, edit, match):
    p = tmp_path / "camchain.yaml"
    p.write_text(CAMCHAIN.replace(*edit, 1))
    with pytest.raises(CalibrationError, match=match):
        load_camchain(p)


def test_opencv_filestorage(tmp_path, rng):
    p = str(tmp_path / "cam.yaml")
    K = np.array([[410.0, 0, 321.0], [0, 412.0, 239.0], [0, 0, 1]])
    dist = np.array([[-0.25, 0.06, 1e-3, -2e-4, -0.01]])
    fs = cv2.FileStorage(p, cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", dist)
    fs.release()
    cam = load_camera(p)
    np.testing.assert_allclose(np.asarray(cam.params), [410, 412, 321, 239, *dist[0]])
    text = open(p).read().replace("image_width: 640\n", "")
    open(p, "w").write(text)
    with pytest.raises(CalibrationError, match="image_width is missing"):
        load_camera(p)


def test_ocamcalib(tmp_path):
    p = tmp_path / "calib_results.txt"
    p.write_text(OCAM)
    cam = load_camera(p, expect_width=640, expect_height=480)
    params = np.asarray(cam.params)
    assert cam.model == "omni" and cam.width == 640 and cam.height == 480
    np.testing.assert_allclose(params[:5], [240.5, 320.25, 1.001407, -0.000818, 0.000221])
    np.testing.assert_allclose(params[5:10], [-271.6972, 0, 1.840940e-03, -2.741744e-06, 8.024838e-10])
    p.write_text(OCAM.replace("5 400.1 250.2 -10.3 5.4 1.2", "6 400.1 250.2"))
    with pytest.raises(CalibrationError, match="invpol"):
        load_camera(p)
    p.write_text("hello: world\n")
    with pytest.raises(CalibrationError, match="not a Kalibr camchain"):
        load_camera(p)
