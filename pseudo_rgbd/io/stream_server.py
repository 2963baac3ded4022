"""A local MJPEG stream (HTTP on 127.0.0.1) that plays a sequence's frames at a fixed rate: a camera's live
stream, reproducibly, for `bench --stream HZ` and the live-input tests."""

from __future__ import annotations

import http.server
import socketserver
import threading
import time

import cv2
import numpy as np


class MjpegServer:
    """Serves ``images`` (RGB uint8) as multipart/x-mixed-replace JPEGs at ``hz``, all of them to each client from
    its connection on, then ends the stream. ``url``: http://127.0.0.1:PORT/stream.mjpg. A context manager."""

    def __init__(self, images: list[np.ndarray], hz: float, quality: int = 95):
        if hz <= 0:
            raise ValueError(f"stream rate {hz}: expected a positive number of frames per second")
        jpgs = [cv2.imencode(".jpg", cv2.cvtColor(im, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])[1]
                .tobytes() for im in images]
        period = 1.0 / hz

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
                self.end_headers()
                t0 = time.monotonic()
                for k, j in enumerate(jpgs):
                    wait = t0 + k * period - time.monotonic()
                    if wait > 0:
                        time.sleep(wait)
                    try:
                        self.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n"
                                         % len(j) + j + b"\r\n")
                    except (BrokenPipeError, ConnectionResetError):
                        return

            def log_message(self, *args):
                pass

        self.n_frames = len(jpgs)
        self._server = socketserver.ThreadingTCPServer(("127.0.0.1", 0), Handler)
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()
        self.url = f"http://127.0.0.1:{self._server.server_address[1]}/stream.mjpg"

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()

    def __enter__(self) -> "MjpegServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
