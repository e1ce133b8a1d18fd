"""aec-events view: what it draws of a recording and of a live run, and Rerun's web viewer
showing it in a real headless browser."""

import base64
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from aec_events.pictures import BACKGROUND_RGB, OFF_RGB
from aec_events.recording import RecordingReader, RecordingWriter
from helpers import free_endpoint, wait_for

rerun = pytest.importorskip("rerun", reason="aec-events view needs rerun-sdk (pip install -e '.[view]')")
RECORDINGS = Path(__file__).resolve().parents[1] / "recordings"
VIEW = [sys.executable, "-m", "aec_events.cli", "view"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A lock-step run's recording (the sample, with the writer's pictures) and a run folder
    with a short run's policy."""
    from aec_events.config import TrainConfig
    from aec_events.embedded import EmbeddedTrainer
    from aec_events.policy_file import save_policy
    folder = tmp_path_factory.mktemp("view")
    reader = RecordingReader(RECORDINGS / "up_lockstep.mcap")
    with RecordingWriter(folder / "run.mcap", reader.info) as writer:
        for _, message, _ in reader.messages():
            writer.write(message)
    trainer = EmbeddedTrainer(TrainConfig(iterations=20, n_subspaces=16, threads=1, sensor_worker="thread"))
    trainer.train(progress=False)
    (folder / "run").mkdir()
    save_policy(trainer, folder / "run" / "policy.pt")
    return folder / "run.mcap", folder / "run"


def drawn(rrd):
    """{entity path: rows} of a Rerun file, read by Rerun's own reader."""
    from rerun.chunk import RrdReader
    rows = {}
    for chunk in RrdReader(rrd).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


PANELS = ["/eyes/left/events", "/eyes/right/events", "/torsion/cycloversion", "/torsion/cyclovergence",
          "/torsion/cyclovergence_l2", "/reward"] + [f"/windows/{e}/{p}" for e in ("left", "right") for p in ("pre", "post")]


def test_a_recording_is_drawn_with_every_panel(run, tmp_path):
    recording, folder = run
    done = subprocess.run([*VIEW, str(recording), "--run", str(folder), "--save", str(tmp_path / "run.rrd")],
                          capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = drawn(tmp_path / "run.rrd")
    assert all(rows.get(p, 0) > 0 for p in PANELS + ["/policies"]), rows
    assert rows["/reward"] == rows["/torsion/cyclovergence"] == 20       # one per iteration
    assert rows["/windows/left/pre"] == 2                                # one per fixation
    images = RecordingReader(recording).channels()["aec/view/left/image"][1]
    assert rows["/eyes/left/events"] == images  # the view draws what the recording's writer drew


def test_a_live_run_is_drawn_as_it_comes_and_bad_sources_are_named(run, tmp_path):
    from aec_events.transport import open_session
    recording, _ = run
    endpoint = free_endpoint()
    router = open_session(listen=[endpoint], mode="router")
    try:
        view = subprocess.Popen([*VIEW, "--connect", endpoint, "--save", str(tmp_path / "live.rrd"), "--idle-s", "2"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        assert wait_for(lambda: len(list(router.liveliness().get("aec/alive/view"))) == 1, timeout=60)
        for record in RecordingReader(recording).records():
            router.put(record.key, record.payload, encoding=record.typename)
        _, err = view.communicate(timeout=60)
        assert view.returncode == 0, err[-2000:]
    finally:
        router.close()
    rows = drawn(tmp_path / "live.rrd")
    assert all(rows.get(p, 0) > 0 for p in PANELS), rows
    absent = subprocess.run([*VIEW, "--run", str(tmp_path / "absent")], capture_output=True, text=True, timeout=60)
    assert absent.returncode == 2 and "absent: no such run folder" in absent.stderr


class Browser:
    """Headless Chromium driven over the DevTools protocol on a pipe (fd 3 in, fd 4 out), no
    library between."""

    def __init__(self, exe, profile, width=1280, height=800):
        ours, theirs = os.pipe(), os.pipe()  # (their read, our write), (our read, their write)

        def pipes():  # in the child: the protocol's fds 3 and 4, by copies above every fd involved
            import fcntl
            above = max(ours[0], theirs[1], 4) + 1
            copies = [fcntl.fcntl(fd, fcntl.F_DUPFD, above) for fd in (ours[0], theirs[1])]
            os.dup2(copies[0], 3), os.dup2(copies[1], 4)
        # WebGL 2 by SwiftShader, Chromium's CPU renderer: Rerun's viewer draws with it
        flags = ["--headless", "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
                 "--enable-unsafe-swiftshader", f"--user-data-dir={profile}", f"--window-size={width},{height}",
                 "--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE 127.0.0.1", "--remote-debugging-pipe"]
        self.process = subprocess.Popen([exe, *flags, "about:blank"], preexec_fn=pipes, close_fds=False,
                                        stdout=subprocess.DEVNULL, stderr=open(Path(profile).with_suffix(".log"), "w"))
        os.close(ours[0]), os.close(theirs[1])
        self.to, self.back = os.fdopen(ours[1], "wb", 0), os.fdopen(theirs[0], "rb", 0)
        self.buffer, self.id, self.console = b"", 0, []
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        for method in ("Page.enable", "Runtime.enable"):
            self.call(method, self.session)
        self.call("Emulation.setDeviceMetricsOverride", self.session, width=width, height=height,
                  deviceScaleFactor=1, mobile=False)

    def call(self, method, session=None, **params):
        self.id += 1
        self.to.write(json.dumps({"id": self.id, "method": method, "params": params,
                                  **({"sessionId": session} if session else {})}).encode() + b"\0")
        while True:
            while b"\0" not in self.buffer:
                chunk = self.back.read(1 << 16)
                if not chunk:
                    raise RuntimeError("chromium went away")
                self.buffer += chunk
            raw, self.buffer = self.buffer.split(b"\0", 1)
            message = json.loads(raw)
            if message.get("method") == "Runtime.consoleAPICalled":
                self.console.append(" ".join(str(a.get("value", "")) for a in message["params"]["args"]))
            if message.get("id") == self.id:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message["result"]

    def screenshot(self) -> np.ndarray:
        import cv2
        data = base64.b64decode(self.call("Page.captureScreenshot", self.session, format="png")["data"])
        return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]  # RGB

    def close(self):
        self.process.kill()
        self.process.wait()


def near(pixels, rgb, tolerance=4):
    return (np.abs(pixels.astype(int) - rgb) <= tolerance).all(-1)


def test_the_viewer_shows_both_eyes_events_in_a_headless_browser(run, tmp_path):
    exe = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)
    if exe is None:
        if os.environ.get("CI") == "true":
            pytest.fail("chromium is not installed (.ci/run installs it)")
        pytest.skip("no chromium on this machine (apt-get install chromium)")
    recording, _ = run
    web, grpc = (int(free_endpoint().rsplit(":", 1)[1]) for _ in range(2))
    log = tmp_path / "view.err"
    view = subprocess.Popen([*VIEW, str(recording), "--web-port", str(web), "--grpc-port", str(grpc)],
                            stdout=subprocess.DEVNULL, stderr=open(log, "w"))
    browser = None
    try:  # the URL, then "serving" once everything is drawn
        assert wait_for(lambda: "serving" in log.read_text() or view.poll() is not None, timeout=120)
        assert view.poll() is None, log.read_text()[-2000:]
        url = re.search(r"viewer at (\S+)", log.read_text()).group(1)
        browser = Browser(exe, tmp_path / "profile")
        browser.call("Page.navigate", browser.session, url=url)
        end, shown = time.monotonic() + 150, None
        while time.monotonic() < end and shown is None:  # the wasm loads, connects, draws
            time.sleep(2)
            shot = browser.screenshot()
            top = shot[40: int(shot.shape[0] * 0.55)]  # the two event views, under the top bar
            halves = [top[:, : top.shape[1] // 2], top[:, top.shape[1] // 2:]]
            if all(near(h, BACKGROUND_RGB).mean() > 0.1 and near(h, OFF_RGB).sum() > 200 for h in halves):
                shown = shot
        import cv2
        cv2.imwrite(str(tmp_path / "viewer.png"), shot[:, :, ::-1])  # the last look, for whoever reads a failure
        assert shown is not None, f"no event views after 150 s ({tmp_path / 'viewer.png'}); console: {browser.console[-20:]}"
        assert any("App started" in line for line in browser.console)
    finally:
        if browser is not None:
            browser.close()
        view.kill()
        view.wait()
