import shutil
import subprocess

import cv2
import numpy as np
import pdfplumber
import pytest
from typer.testing import CliRunner

from jointvision.camera.board import load_board_spec
from jointvision.camera.calibration import BoardDetector
from jointvision.cli import app

runner = CliRunner()


def test_board_files(tmp_path):
    r = runner.invoke(app, ["board", "--out", str(tmp_path / "board.pdf")])
    assert r.exit_code == 0, r.output
    spec = load_board_spec(tmp_path / "board.toml")
    assert (spec.squares_x, spec.squares_y, spec.square_mm, spec.dictionary) == (11, 8, 15.6, "DICT_6X6_250")
    # the PNG is the board at 300 dpi: detected whole, corners on the 15.6 mm grid
    img = cv2.imread(str(tmp_path / "board.png"), cv2.IMREAD_GRAYSCALE)
    padded = cv2.copyMakeBorder(img, 40, 40, 40, 40, cv2.BORDER_CONSTANT, value=255)
    view = BoardDetector(spec).detect(padded)
    assert view is not None and len(view.image_points) == 70
    px_per_mm = 300 / 25.4
    predicted = view.object_points[:, :2] * px_per_mm - 0.5 + 40
    assert np.abs(view.image_points - predicted).max() < 0.5
    # the PDF's black squares are 15.6 mm
    with pdfplumber.open(str(tmp_path / "board.pdf")) as pdf:
        k = 72 / 25.4
        squares = [r for r in pdf.pages[0].rects if abs(r["width"] / k - 15.6) < 1e-4]
        assert len(squares) == 44 and all(abs(r["height"] / k - 15.6) < 1e-4 for r in squares)
    assert "<svg" in (tmp_path / "board.svg").read_text()


@pytest.mark.skipif(shutil.which("pdftoppm") is None, reason="poppler's pdftoppm is not installed")
def test_board_pdf_in_a_real_renderer(tmp_path):
    runner.invoke(app, ["board", "--out", str(tmp_path / "board.pdf"), "--squares-x", "7", "--squares-y", "5",
                        "--square-mm", "25", "--marker-mm", "18"])
    subprocess.run(["pdftoppm", "-r", "200", "-gray", "-png", str(tmp_path / "board.pdf"), str(tmp_path / "page")],
                   check=True)
    page = cv2.imread(str(next(tmp_path.glob("page*.png"))), cv2.IMREAD_GRAYSCALE)
    view = BoardDetector(load_board_spec(tmp_path / "board.toml")).detect(page)
    assert view is not None and len(view.image_points) == 24
    # corner spacing on the rendered page: 25 mm at 200 dpi (the renderer snaps each edge to a pixel)
    pts = view.image_points[np.argsort(view.object_points[:, 0] + 1000 * view.object_points[:, 1])]
    assert np.allclose(np.linalg.norm(np.diff(pts[:6], axis=0), axis=1), 25 * 200 / 25.4, atol=1.0)
    assert np.linalg.norm(pts[5] - pts[0]) == pytest.approx(5 * 25 * 200 / 25.4, abs=1.0)


def test_markers(tmp_path):
    r = runner.invoke(app, ["markers", "--out", str(tmp_path / "m.pdf"), "--ids", "30,42,7"])
    assert r.exit_code == 0, r.output
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    for i in (30, 42, 7):
        img = cv2.imread(str(tmp_path / f"m_id{i}.png"), cv2.IMREAD_GRAYSCALE)
        padded = cv2.copyMakeBorder(img, 20, 20, 20, 20, cv2.BORDER_CONSTANT, value=128)
        _, ids, _ = det.detectMarkers(padded)
        assert ids is not None and ids.ravel().tolist() == [i]
        assert img.shape[0] == round(11 * 600 / 25.4)
    assert (tmp_path / "m.pdf").read_bytes().startswith(b"%PDF-")


@pytest.mark.parametrize("args,message", [
    (["board", "--squares-x", "30"], "use --page A2 (the smallest that fits)"),
    (["board", "--squares-x", "30", "--square-mm", "100", "--marker-mm", "50"], "fewer or smaller squares"),
    (["board", "--page", "5x5"], "10-5000 mm"),
    (["board", "--page", "B7"], "unknown page size 'B7'"),
    (["board", "--dictionary", "DICT_4X4_50", "--squares-x", "12", "--squares-y", "10"], "needs 60 markers"),
    (["board", "--marker-mm", "20"], "smaller than the square"),
    (["markers", "--ids", "30,77"], "not in DICT_4X4_50"),
    (["markers", "--ids", "a,b"], "--ids wants numbers"),
    (["markers", "--platform-mm", "8"], "no larger than its platform"),
])
def test_bad_print_requests(tmp_path, args, message):
    r = runner.invoke(app, [*args, "--out", str(tmp_path / "x.pdf")])
    assert r.exit_code == 2, r.output
    assert message in r.output
    assert not list(tmp_path.iterdir())  # nothing half-written


OPENCV_BOARD = ["--squares-x", "5", "--squares-y", "7", "--square-mm", "40", "--marker-mm", "20"]  # its tutorial's


def _page_mm(pdf_path):
    with pdfplumber.open(str(pdf_path)) as pdf:
        page = pdf.pages[0]
        return round(float(page.width) * 25.4 / 72, 1), round(float(page.height) * 25.4 / 72, 1)


class TestAnyBoard:
    def test_a_board_larger_than_a4_names_the_page_it_fits(self, tmp_path):
        r = runner.invoke(app, ["board", *OPENCV_BOARD, "--out", str(tmp_path / "b.pdf")])
        assert r.exit_code == 2 and "use --page A3 (the smallest that fits)" in r.output
        assert not list(tmp_path.iterdir())
        r = runner.invoke(app, ["board", *OPENCV_BOARD, "--page", "A3", "--dpi", "72", "--out",
                                str(tmp_path / "b.pdf")])
        assert r.exit_code == 0, r.output
        assert _page_mm(tmp_path / "b.pdf") == (297.0, 420.0)
        spec = load_board_spec(tmp_path / "b.toml")
        assert (spec.squares_x, spec.squares_y, spec.square_mm, spec.marker_mm) == (5, 7, 40.0, 20.0)

    def test_no_page_writes_the_board_file_alone(self, tmp_path):
        r = runner.invoke(app, ["board", *OPENCV_BOARD, "--page", "none", "--out", str(tmp_path / "cv.pdf")])
        assert r.exit_code == 0, r.output
        assert sorted(p.name for p in tmp_path.iterdir()) == ["cv.toml"]
        spec = load_board_spec(tmp_path / "cv.toml")
        assert (spec.squares_x, spec.squares_y, spec.square_mm, spec.marker_mm, spec.dictionary) == (
            5, 7, 40.0, 20.0, "DICT_6X6_250")

    @pytest.mark.parametrize(("page", "size_mm"), [("Letter", (279.4, 215.9)), ("300x250", (300.0, 250.0))])
    def test_turned_and_custom_pages(self, tmp_path, page, size_mm):
        # 14 x 8 squares of 15.6 mm (218.4 mm wide) fit Letter only turned
        r = runner.invoke(app, ["board", "--squares-x", "14", "--page", page, "--dpi", "72", "--out",
                                str(tmp_path / "b.pdf")])
        assert r.exit_code == 0, r.output
        assert _page_mm(tmp_path / "b.pdf") == size_mm
