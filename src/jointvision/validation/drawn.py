"""Angles read off images by a person: lines drawn along the links in an SVG (as in Inkscape), or two lines
clicked along the links in a small local web page."""

from __future__ import annotations

import base64
import csv
import json
import math
import threading
import time
from collections.abc import Callable, Sequence
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..files import check_writable, shown


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    d = b - a
    u = float(np.clip((p - a) @ d / float(d @ d), 0.0, 1.0)) if float(d @ d) > 0 else 0.0
    return float(np.linalg.norm(p - (a + u * d)))


def link_angle_deg(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray, y_down: bool = True) -> float:
    """The joint angle from a line along the proximal link (a0, a1) and one along the distal link (b0, b1),
    whichever way each was drawn: the proximal line is taken towards the joint (its end nearer the distal
    line), the distal one away from it (its end nearer the proximal line first). 0 deg for a straight
    instrument; counter-clockwise as seen positive (``y_down``: image coordinates, y pointing down); in
    (-180, 180]."""
    a0, a1, b0, b1 = (np.asarray(v, float) for v in (a0, a1, b0, b1))
    if _segment_distance(a0, b0, b1) < _segment_distance(a1, b0, b1):
        a0, a1 = a1, a0
    if _segment_distance(b1, a0, a1) < _segment_distance(b0, a0, a1):
        b0, b1 = b1, b0
    da, db = a1 - a0, b1 - b0
    if not (np.linalg.norm(da) > 0 and np.linalg.norm(db) > 0):
        raise ConfigError("a line needs two different points")
    ang = math.degrees(math.atan2(float(da[0] * db[1] - da[1] * db[0]), float(da @ db)))
    ang = -ang if y_down else ang
    return 180.0 if ang == -180.0 else ang


def lines_angle_deg(points: Sequence[float]) -> float:
    """The joint angle from line 1 (x1,y1 - x2,y2, along the proximal link) to line 2 (x3,y3 - x4,y4, along
    the distal link) in image pixels, counter-clockwise as seen on the image positive (image y points down),
    in (-180, 180]; the order of each line's two points does not matter (``link_angle_deg``)."""
    if len(points) != 8 or not all(math.isfinite(v) for v in points):
        raise ConfigError("two lines need eight finite numbers: x1,y1,x2,y2,x3,y3,x4,y4")
    x1, y1, x2, y2, x3, y3, x4, y4 = points
    if math.hypot(x2 - x1, y2 - y1) == 0 or math.hypot(x4 - x3, y4 - y3) == 0:
        raise ConfigError("a line needs two different points")
    return link_angle_deg(np.array([x1, y1]), np.array([x2, y2]), np.array([x3, y3]), np.array([x4, y4]))


def read_lines_csv(path: str | Path) -> dict[str, float]:
    """The angles of a CSV written by 'measure-lines', by image file name (the last measurement of an image
    counts)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"lines CSV {path} does not exist")
    try:
        with path.open(newline="", encoding="utf-8", errors="replace") as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, csv.Error) as exc:
        raise ConfigError(f"lines CSV {path} cannot be read ({exc})") from None
    if not rows or not {"image", "angle_deg"} <= set(rows[0]):
        raise ConfigError(f"{path}: not a CSV written by 'jointvision measure-lines' (needs image, angle_deg)")
    out: dict[str, float] = {}
    for line, r in enumerate(rows, start=2):
        try:
            out[Path(r["image"] or "").name] = float(r["angle_deg"])
        except (TypeError, ValueError):
            raise ConfigError(f"{path}: line {line}: angle_deg must be a number, got {shown(r['angle_deg'])}") from None
    return out


def image_size_px(path: Path) -> tuple[int, int]:
    """(width, height) of a PNG or JPEG image, px; ConfigError when the file is not one."""
    import cv2

    try:
        img = cv2.imdecode(np.fromfile(path, np.uint8), cv2.IMREAD_UNCHANGED)
    except (OSError, ValueError):
        img = None
    if img is None:
        raise ConfigError(f"image {path} cannot be read as an image (is it a PNG or JPEG?)")
    return int(img.shape[1]), int(img.shape[0])


class LinesRecorder:
    """Appends each measurement (time, image, points, angle) to a CSV, flushed at once."""

    COLUMNS = ["time_s", "image", "x1_px", "y1_px", "x2_px", "y2_px", "x3_px", "y3_px", "x4_px", "y4_px", "angle_deg"]

    def __init__(self, image: str | Path, out_path: str | Path) -> None:
        self.image = Path(image)
        if not self.image.is_file():
            raise ConfigError(f"image {self.image} does not exist")
        self.width_px, self.height_px = image_size_px(self.image)
        self.out_path = Path(out_path)
        if self.out_path.exists() and self.out_path.resolve() == self.image.resolve():
            raise ConfigError(f"output {self.out_path} is the image: choose another --out")
        if self.out_path.is_file() and self.out_path.stat().st_size:
            with self.out_path.open(encoding="utf-8", errors="replace") as fh:
                first = fh.readline().strip()
            if first != ",".join(self.COLUMNS):
                raise ConfigError(f"{self.out_path} exists and is not a CSV of measured lines: choose another --out")
        check_writable(self.out_path)

    def record(self, points: Sequence[float]) -> float:
        """The angle of the two lines ``points`` (x1,y1,...,x4,y4 px, each point on the image), appended."""
        angle = lines_angle_deg(points)
        for k in range(4):
            x, y = points[2 * k], points[2 * k + 1]
            if not (0 <= x <= self.width_px and 0 <= y <= self.height_px):
                raise ConfigError(f"point {k + 1} ({x:g}, {y:g}) px is outside the image ({self.width_px}x"
                                  f"{self.height_px} px)")
        new = not self.out_path.exists() or self.out_path.stat().st_size == 0
        with self.out_path.open("a", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            if new:
                w.writerow(self.COLUMNS)
            w.writerow([f"{time.time():.3f}", str(self.image), *(f"{v:.2f}" for v in points), f"{angle:.4f}"])
        return angle


_PAGE = """<!DOCTYPE html><html><head><meta charset="utf-8"><title>jointvision: measure lines</title>
<style>body{font-family:sans-serif;margin:1em}canvas{border:1px solid #888;cursor:crosshair;max-width:100%}</style>
</head><body><p id="msg">Click two points along the proximal link, then two along the distal link.</p>
<canvas id="c"></canvas><script>
const img=new Image(); const c=document.getElementById('c'); const g=c.getContext('2d'); let pts=[];
img.onload=()=>{c.width=img.width;c.height=img.height;draw();}; img.src='data:image/MIME;base64,DATA';
function draw(){g.drawImage(img,0,0);g.lineWidth=2;
 for(let i=0;i<pts.length;i++){g.fillStyle=i<2?'#e22':'#22e';g.fillRect(pts[i][0]-3,pts[i][1]-3,6,6);}
 for(let k=0;k+1<pts.length;k+=2){g.strokeStyle=k<2?'#e22':'#22e';g.beginPath();
  g.moveTo(pts[k][0],pts[k][1]);g.lineTo(pts[k+1][0],pts[k+1][1]);g.stroke();}}
c.onclick=e=>{const r=c.getBoundingClientRect();const s=c.width/r.width;
 pts.push([(e.clientX-r.left)*s,(e.clientY-r.top)*s]);draw();
 if(pts.length==4){fetch('/angle',{method:'POST',body:JSON.stringify(pts.flat())}).then(r=>r.json()).then(j=>{
  document.getElementById('msg').textContent=j.error?j.error:('angle '+j.angle_deg.toFixed(2)+
  ' deg, saved. Click again for another measurement.');pts=[];});}};
</script></body></html>"""


def page_html(image: Path) -> str:
    mime = "png" if image.suffix.lower() == ".png" else "jpeg"
    data = base64.b64encode(image.read_bytes()).decode()
    return _PAGE.replace("MIME", mime).replace("DATA", data)


#: host names a loopback page is reached under
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]")
_MAX_BODY_BYTES = 4096


def _host_name(value: str) -> str:
    """The host of a Host header or an Origin URL, without scheme and port."""
    v = value.strip().lower()
    if "://" in v:
        v = v.split("://", 1)[1]
    v = v.split("/", 1)[0]
    if v.startswith("["):
        return v.split("]", 1)[0] + "]"
    return v.rsplit(":", 1)[0] if ":" in v else v


def make_server(rec: LinesRecorder, port: int = 0) -> ThreadingHTTPServer:
    """An HTTP server on 127.0.0.1: GET / shows the page, POST /angle records eight numbers.

    Requests whose Host or Origin is not a loopback name are refused (a page on another site cannot post to
    it); anything but GET / and POST /angle is answered 404 or 405; a measurement that cannot be written is
    reported to the page; a client that goes away is ignored."""
    html = page_html(rec.image).encode()

    class Handler(BaseHTTPRequestHandler):
        def log_message(self, *args: object) -> None:  # quiet
            pass

        def _send(self, code: int, body: bytes, kind: str) -> None:
            try:
                self.send_response(code)
                self.send_header("Content-Type", kind)
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)
            except (BrokenPipeError, ConnectionResetError):  # the client went away
                pass

        def _json(self, code: int, body: dict) -> None:
            self._send(code, json.dumps(body).encode(), "application/json")

        def _local(self) -> bool:
            host = self.headers.get("Host")
            origin = self.headers.get("Origin")
            if host is None or _host_name(host) not in LOOPBACK_HOSTS:
                return False
            return origin is None or _host_name(origin) in LOOPBACK_HOSTS

        def do_GET(self) -> None:  # noqa: N802
            if not self._local():
                self._json(403, {"error": "only pages on this computer may use this server"})
            elif self.path.split("?", 1)[0] != "/":
                self._json(404, {"error": "not found"})
            else:
                self._send(200, html, "text/html; charset=utf-8")

        def do_POST(self) -> None:  # noqa: N802
            if not self._local():
                self._json(403, {"error": "only pages on this computer may use this server"})
                return
            if self.path != "/angle":
                self._json(404, {"error": "not found"})
                return
            try:
                n = int(self.headers.get("Content-Length", "0"))
                if not 0 < n <= _MAX_BODY_BYTES:
                    raise ValueError("the request must hold eight numbers")
                pts = [float(v) for v in json.loads(self.rfile.read(n))]
                body = {"angle_deg": rec.record(pts)}
            except (ValueError, TypeError, ConfigError) as exc:
                body = {"error": str(exc)}
            except OSError as exc:
                body = {"error": f"cannot write {rec.out_path}: {exc.strerror or exc}"}
            self._json(200, body)

        def do_PUT(self) -> None:  # noqa: N802
            self._json(405, {"error": "method not allowed"})

        do_DELETE = do_PATCH = do_PUT  # noqa: N815

    class Server(ThreadingHTTPServer):
        daemon_threads = True

        def handle_error(self, request: object, client_address: object) -> None:  # a client that went away
            pass

    return Server(("127.0.0.1", port), Handler)


def serve_lines_page(rec: LinesRecorder, port: int, announce: Callable[[str], None]) -> None:
    server = make_server(rec, port)
    announce(f"http://127.0.0.1:{server.server_address[1]}/")
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        while thread.is_alive():
            thread.join(0.5)
    finally:
        server.shutdown()


def svg_lines(path: str | Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """Lines drawn in an SVG (``line`` elements and ``path`` elements, straight or curved: a path counts from its
    first to its last point), in document order, as (start, end) points with every transform applied, read by
    svgelements."""
    import svgelements

    try:
        doc = svgelements.SVG.parse(str(path), reify=True)
        out: list[tuple[np.ndarray, np.ndarray]] = []
        for el in doc.elements():
            if isinstance(el, svgelements.SimpleLine):
                ends = ((el.x1, el.y1), (el.x2, el.y2))
            elif isinstance(el, svgelements.Path) and len(el) and el.first_point is not None:
                ends = ((el.first_point.x, el.first_point.y), (el.current_point.x, el.current_point.y))
            else:
                continue
            a, b = np.array(ends[0], float), np.array(ends[1], float)
            if np.all(np.isfinite(a)) and np.all(np.isfinite(b)):
                out.append((a, b))
    except (OSError, RecursionError, MemoryError) as exc:
        raise ConfigError(f"{path}: not a readable SVG ({type(exc).__name__})") from None
    except Exception as exc:  # noqa: BLE001 - the SVG parser raises many kinds for malformed files
        raise ConfigError(f"{path}: not a readable SVG ({shown(str(exc))})") from None
    return out


def svg_angle_deg(path: str | Path) -> float:
    """The joint angle from the first line (along the proximal link) to the second (along the distal link) of
    an SVG (deg, counter-clockwise on the image positive, in (-180, 180]), whichever way each was drawn."""
    lines = svg_lines(path)
    if len(lines) < 2:
        raise ConfigError(f"{path}: draw one line along each link; found {len(lines)} line(s)")
    (a0, a1), (b0, b1) = lines[:2]
    # SVG user coordinates have y pointing down, as an image's
    return link_angle_deg(a0, a1, b0, b1)
