"""The labelling desk and server without a browser: KITTI lines from velodyne boxes, the checks of an
answer, undo, the batch's commit, and the server's guard (token, paths, parameters)."""

from __future__ import annotations

import http.client
import json
import math
import signal
from pathlib import Path

import numpy as np
import pytest
from label_support import free_port, make_label_run, start_server

from active.labelling.desk import LabelDesk, VeloBox, kitti_line
from active.labelling.server import DeskWorker, create_app
from active.ledger import Ledger
from active.loop import ActiveRun, ledger_path
from active.runs import open_run

TOKEN = "t0ken"


def open_desk(run: Path) -> LabelDesk:
    info, r = open_run(run)
    return LabelDesk(r, info["data"])


@pytest.fixture()
def label_run(tmp_path, kitti_sample) -> Path:
    return make_label_run(tmp_path, kitti_sample)


@pytest.fixture()
def client(label_run):
    import warnings

    with warnings.catch_warnings():  # starlette's notice about its httpx test transport
        warnings.simplefilter("ignore")
        from starlette.testclient import TestClient

    worker = DeskWorker(lambda: open_desk(label_run), log=lambda m: None)
    with TestClient(create_app(worker, TOKEN), base_url="http://127.0.0.1") as c:
        c.worker = worker
        yield c
    worker.close()


def test_kitti_line_of_a_velodyne_box_is_the_label_it_came_from(kitti_sample, tmp_path):
    from kitti import KittiDataset
    from kitti.labels import read_labels

    ds = KittiDataset(kitti_sample)
    for fid in ds.ids():
        calib, lab = ds.calib(fid), ds.labels(fid)
        for k in range(len(lab)):
            h, w, l_ = lab.hwl[k]
            centre = calib.rect_to_velo(lab.centers_rect[k : k + 1])[0]
            # the l axis (rect (cos ry, 0, -sin ry)) in the velodyne frame gives the yaw
            ry = lab.rotation_y[k]
            axis = calib.T_velo_from_rect[:3, :3] @ np.array([math.cos(ry), 0.0, -math.sin(ry)])
            box = VeloBox(*centre, w, l_, h, math.atan2(axis[1], axis[0]))
            line = kitti_line(str(lab.type[k]), box, lab.box2d[k], calib)
            (tmp_path / "000000.txt").write_text(line + "\n")
            back = read_labels(tmp_path / "000000.txt")
            assert back.type[0] == lab.type[k]
            np.testing.assert_allclose(back.hwl[0], lab.hwl[k], atol=1e-4)
            np.testing.assert_allclose(back.location[0], lab.location[k], atol=2e-4)
            assert math.remainder(back.rotation_y[0] - ry, 2 * math.pi) == pytest.approx(0.0, abs=2e-4)


def prefilled(desk: LabelDesk, s: int) -> dict:
    return desk.item(s)["prefill"]["box"]


def test_desk_checks_answers_undoes_and_commits(label_run):
    desk = open_desk(label_run)
    try:
        st = desk.state()
        assert st["step"] == 0 and st["n"] == 3 and st["answered"] == 0
        s1, s2, s3 = st["batch"]
        folder = label_run / "labelling" / "random__r0" / "step_000"
        box = prefilled(desk, s1)
        bad = [
            (0, s1, "Car", {**box, "w": 0.0}, "sizes must be positive"),
            (0, s1, "Car", {**box, "l": 60.0}, "length 60.00 m is not plausible for Car"),
            (0, s1, "Car", {**box, "x": 500.0}, "m from the LiDAR, outside"),
            (0, s1, "Spaceship", box, "unknown class 'Spaceship'"),
            (0, 10**6, "Car", box, "not in the pending batch"),
            (0, "../../etc/passwd", "Car", box, "sample must be an integer"),
            (0, s1, "Car", {**box, "x": float("nan")}, "box x must be a finite number"),
            (3, s1, "Car", box, "step 3 is not pending"),
        ]
        for step, s, t, b, msg in bad:
            with pytest.raises(ValueError, match=msg):
                desk.submit(step, s, t, b)
        assert not folder.exists() or not list(folder.iterdir())  # nothing written
        r1 = desk.submit(0, s1, "Car", box)
        assert (folder / f"{s1}.json").is_file() and r1["class"] == "Small Vehicle"
        assert r1["d"] == pytest.approx(math.dist((0, 0, 0), (box["x"], box["y"], box["z"])), abs=1e-3)
        assert desk.state()["current"] == s2
        # undo takes the answer back: its file goes, the page is shown it again
        assert desk.undo() == s1
        assert not (folder / f"{s1}.json").exists() and desk.state()["current"] == s1
        assert desk.item(s1)["answer"]["type"] == "Car"
        desk.submit(0, s1, "Van", box)
        desk.submit(0, s2, "Background", None)
        with pytest.raises(ValueError, match="not fully answered"):
            desk.complete()
        desk.submit(0, s3, "Skip", None)  # left out of the step: stays unlabelled
        assert desk.complete_ready()
        row = desk.complete()
        assert row["n_labelled"] == 2
        with pytest.raises(ValueError, match="step 0 is already committed"):
            desk.submit(0, s1, "Car", box)
        assert desk.step == 1 and len(desk.batch) == 3
        with Ledger(ledger_path(label_run, "random", 0)) as led:
            samples, labels, _ = led.labelled()
            assert dict(zip(samples.tolist(), labels.tolist())) == {s1: 0, s2: 2}
            assert s3 in led.unlabelled().tolist()
        # step 1 is prefilled from step 0's network: its class and probability
        pf = desk.item(int(desk.batch[0]))["prefill"]
        assert pf["prob"] is not None and pf["class"] in ("Small Vehicle", "Human", "Background")
    finally:
        desk.run.close()


def test_the_last_step_finishes_the_run(tmp_path, kitti_sample):
    run = make_label_run(tmp_path, kitti_sample, steps=0)  # the initial set only
    desk = open_desk(run)
    try:
        for s in desk.state()["batch"]:
            desk.submit(0, s, "Background", None)
        desk.complete()
        assert desk.finished and desk.state() == {"finished": True, "last_step": 0, "run": "random__r0"}
        with pytest.raises(ValueError, match="the run is finished"):
            desk.submit(0, 0, "Background", None)
    finally:
        desk.run.close()
    again = open_desk(run)  # a new desk on the finished run: nothing to label
    try:
        assert again.finished
    finally:
        again.run.close()


def test_a_run_that_needs_no_person_has_no_desk(label_run, tmp_path):
    """The desk takes its batch from the run (`ActiveRun.pending_batch`), which a run whose annotator
    answers every query itself refuses: nothing is drawn or recorded as pending."""
    info, person = open_run(label_run)
    pool, val, test = person.pool, person.val, person.test
    person.close()
    sim = ActiveRun(tmp_path / "sim", "random", 0, person.cfg, pool, val, test, annotator="simulated")
    try:
        with pytest.raises(ValueError, match=r"random__r0: its annotator \(simulated\) answers every query"):
            LabelDesk(sim, info["data"])
        assert sim.ledger.pending() is None
    finally:
        sim.close()


def test_a_batch_of_skips_only_is_refused(label_run):
    desk = open_desk(label_run)
    try:
        a, b, c = desk.state()["batch"]
        desk.submit(0, a, "Skip", None)
        desk.submit(0, b, "Skip", None)
        with pytest.raises(ValueError, match="every sample of the batch would be skipped"):
            desk.submit(0, c, "Skip", None)
    finally:
        desk.run.close()


PATHS = ["/", "/static/app.js", "/static/style.css", "/api/state", "/api/item?sample=0",
         "/api/points?sample=0", "/api/crop?sample=0"]  # fmt: skip


def test_every_request_needs_the_token(client):
    s = client.get("/api/state", headers={"X-Frustal-Token": TOKEN}).json()["current"]
    for path in PATHS:
        path = path.replace("sample=0", f"sample={s}")
        client.cookies.clear()
        assert client.get(path).status_code == 403, path
        assert client.get(path, headers={"X-Frustal-Token": "wrong"}).status_code == 403, path
        sep = "&" if "?" in path else "?"
        assert client.get(f"{path}{sep}token=wrong").status_code == 403, path
        assert client.get(path, headers={"X-Frustal-Token": TOKEN}).status_code == 200, path
    client.cookies.clear()
    body = {"step": 0, "sample": s, "type": "Background"}
    assert client.post("/api/answer", json=body).status_code == 403
    # the page's cookie lets the browser load its files, but a POST needs the header (no cross-site form)
    assert client.get(f"/?token={TOKEN}").status_code == 200
    assert client.get("/static/app.js").status_code == 200  # the cookie set by "/"
    assert client.post("/api/answer", json=body).status_code == 403
    assert client.post(f"/api/answer?token={TOKEN}", json=body).status_code == 403
    assert client.post("/api/undo").status_code == 403
    r = client.post("/api/answer", json=body, headers={"X-Frustal-Token": TOKEN})
    assert r.status_code == 200 and r.json()["saved"]["type"] == "Background"


def test_paths_and_parameters_are_refused(client, label_run):
    h = {"X-Frustal-Token": TOKEN}
    secret = "frustal-secret-content"
    (label_run.parent / "secret.txt").write_text(secret)
    for path in [
        "/api/item?sample=../../etc/passwd",
        "/api/item?sample=/etc/passwd",
        "/api/crop?sample=%2Fetc%2Fpasswd",
        "/api/points?sample=..",
        f"/api/crop?sample={label_run.parent / 'secret.txt'}",
        "/api/state?file=/etc/passwd",
        "/api/state?sample=../x",
        "/static/..%2F..%2Fpyproject.toml",
        "/static/%2e%2e%2fdesk.py",
        "/static/index.html/../desk.py",
        "/static//etc/passwd",
        "/static/desk.py",
        "/etc/passwd",
    ]:
        r = client.get(path, headers=h)
        assert r.status_code in (400, 404), (path, r.status_code)
        assert secret not in r.text and "root:" not in r.text and "import" not in r.text
    for sample in ("../0", "/etc/passwd", "0/../1", -1, 1.5, None):
        r = client.post("/api/answer", json={"step": 0, "sample": sample, "type": "Background"}, headers=h)
        assert r.status_code == 400 and "sample" in r.json()["error"], sample
    r = client.post("/api/answer", content=b"not json", headers=h)
    assert r.status_code == 400 and "not JSON" in r.json()["error"]


def test_the_running_server_refuses_raw_paths(label_run, tmp_path):
    """uvicorn itself, with paths no client library would normalise; and its --max-body."""
    port = free_port()
    proc, url = start_server(label_run, port, tmp_path / "server.log", "--max-body", "2048")
    token = url.split("token=")[1]
    try:
        head = (f"POST /api/answer HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nX-Frustal-Token: {token}\r\n"
                "Content-Length: 2049\r\n\r\n")  # fmt: skip
        reply = raw_reply(port, head.encode() + b" " * 100)
        assert reply.startswith("HTTP/1.1 413") and "more than the 2048 bytes" in reply, reply[:300]
        for path in ["/static/../desk.py", "/static/../../../../../../etc/passwd", "//etc/passwd",
                     "/static/%2e%2e/desk.py", "/static/..\\desk.py", "/api/../static/app.js"]:  # fmt: skip
            con = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
            con.putrequest("GET", path, skip_accept_encoding=True)
            con.putheader("X-Frustal-Token", token)
            con.endheaders()
            r = con.getresponse()
            body = r.read().decode(errors="replace")
            assert r.status in (400, 404), (path, r.status)
            assert "import" not in body and "root:" not in body
            con.close()
        con = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        con.request("GET", "/api/state")
        assert con.getresponse().status == 403
        con = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        con.request("GET", "/api/state", headers={"X-Frustal-Token": token})
        assert json.loads(con.getresponse().read())["step"] == 0
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)


def test_the_body_limit_option(tmp_path, capsys):
    from active.labelling import cli, server
    from frustal.cli import main

    assert cli.MAX_BODY == server.MAX_BODY  # the option's default is the server's
    assert main(["label", str(tmp_path), "--max-body", "100"]) == 1
    assert "--max-body 100: must be at least 1024 bytes" in capsys.readouterr().err


def test_a_frame_without_its_image_still_shows_its_views(tmp_path, kitti_sample):
    import shutil

    data = tmp_path / "data"
    shutil.copytree(kitti_sample, data)  # a private copy: one image removed below
    run = make_label_run(tmp_path, data, copies=1, initial_per_class=3)
    desk = open_desk(run)
    try:
        batch = desk.state()["batch"]
        fid = str(desk.pool.table[batch[0]]["frame_id"])
        (data / "training" / "image_2" / f"{fid}.png").unlink()
        item = desk.item(batch[0])
        assert item["velo_to_crop"] is None and item["frame_id"] == fid
        assert len(desk.points(batch[0])) > 0
        with pytest.raises(ValueError, match="cannot read image"):
            desk.crop_png(batch[0])
    finally:
        desk.run.close()


# --- bad requests: each a 4xx with a one-line JSON reason, never a traceback ------------------------------


def refused(r, status: int | tuple[int, ...] = 400) -> str:
    """The reason of a refusal, checked to be ``status`` with a one-line JSON ``error``."""
    want = status if isinstance(status, tuple) else (status,)
    assert r.status_code in want, (r.status_code, r.text[:200])
    assert r.headers["content-type"].startswith("application/json"), r.headers["content-type"]
    reason = r.json()["error"]
    assert isinstance(reason, str) and reason and "\n" not in reason and "Traceback" not in reason
    return reason


def answer_body(s: int, box: dict, step: int = 0, kind: str = "Car") -> dict:
    return {"step": step, "sample": s, "type": kind, "box": box}


def test_a_token_of_any_characters_is_refused_not_an_error(client):
    for path in ["/api/state?token=%C3%A9", "/?token=%C3%A9t0ken", "/api/state?token=%E2%80%AE"]:
        client.cookies.clear()
        refused(client.get(path), 403)
    client.cookies.clear()
    refused(client.get("/api/state", headers={"X-Frustal-Token": "é".encode()}), 403)
    refused(client.get("/api/state", headers={"Cookie": "frustal_token=\u00e9t0ken".encode()}), 403)
    refused(client.post("/api/answer", json={}, headers={"X-Frustal-Token": "tö".encode()}), 403)


def test_numbers_beyond_range_are_refused(client):
    h = {"X-Frustal-Token": TOKEN, "Content-Type": "application/json"}
    s = client.get("/api/state", headers=h).json()["current"]
    box = client.get(f"/api/item?sample={s}", headers=h).json()["prefill"]["box"]
    huge = "1" + "0" * 400  # 10**400 as a JSON integer
    for key in ("x", "yaw", "w"):
        text = json.dumps(answer_body(s, {**box, key: "HUGE"})).replace('"HUGE"', huge)
        assert "401 digits" in refused(client.post("/api/answer", content=text, headers=h))
    text = json.dumps(answer_body(s, box)).replace('"step": 0', '"step": ' + "9" * 5000)
    assert "digits" in refused(client.post("/api/answer", content=text, headers=h))
    for bad in ('{"x": 1e400}', '{"x": NaN}', '{"x": -Infinity}'):
        refused(client.post("/api/answer", content=bad, headers=h))
    reason = refused(client.post("/api/answer", json=answer_body(s, {**box, "yaw": 1e308}), headers=h))
    assert "yaw" in reason
    assert not (client.worker.desk.step_dir(0) / f"{s}.json").exists()


def test_deep_nesting_bad_utf8_and_wrong_shapes_are_refused(client):
    h = {"X-Frustal-Token": TOKEN}
    assert "nests deeper" in refused(client.post("/api/answer", content=b"[" * 100_000, headers=h))
    deep = b'{"a":' * 20 + b"1" + b"}" * 20
    assert "nests deeper" in refused(client.post("/api/answer", content=deep, headers=h))
    assert "UTF-8" in refused(client.post("/api/answer", content=b'{"step": "\xff"}', headers=h))
    for body in ("[]", "3", '"x"', "null", '{"box": [1, 2]}', '{"step": 0, "sample": [0]}'):
        refused(client.post("/api/answer", content=body, headers=h))


def test_the_body_limit(client, label_run):
    h = {"X-Frustal-Token": TOKEN}
    reason = refused(client.post("/api/answer", content=b" " * 2_000_001, headers=h), 413)
    assert "more than the 1000000 bytes" in reason
    # configurable: a tiny limit refuses an ordinary answer
    worker = client.worker
    from starlette.testclient import TestClient

    with TestClient(create_app(worker, TOKEN, max_body=64), base_url="http://127.0.0.1") as small:
        s = small.get("/api/state", headers=h).json()["current"]
        body = {"step": 0, "sample": s, "type": "Background", "pad": "x" * 100}
        refused(small.post("/api/answer", json=body, headers=h), 413)


def test_an_answer_is_never_written_through_a_planted_link(client, tmp_path):
    # the probe: a link planted at an answer's file was written through to what it named
    h = {"X-Frustal-Token": TOKEN}
    st = client.get("/api/state", headers=h).json()
    folder = client.worker.desk.step_dir(st["step"])
    folder.mkdir(parents=True, exist_ok=True)
    victim = tmp_path / "victim.json"
    victim.write_text('{"theirs": 1}')
    (folder / f"{st['current']}.json").symlink_to(victim)
    body = {"step": st["step"], "sample": st["current"], "type": "Background"}
    reason = refused(client.post("/api/answer", json=body, headers=h), 409)
    assert "is a symbolic link" in reason and victim.read_text() == '{"theirs": 1}'


def test_sample_ids_in_other_digits_are_refused(client, label_run):
    h = {"X-Frustal-Token": TOKEN}
    s = client.get("/api/state", headers=h).json()["current"]
    arabic = "".join(chr(0x0660 + int(c)) for c in str(s))  # "١٠٨" for 108
    for sample in (arabic, f"+{s}", f"{s}.0", f"0x{s:x}", "\u0967"):
        body = {"step": 0, "sample": sample, "type": "Background"}
        reason = refused(client.post("/api/answer", json=body, headers=h))
        assert "sample must be an integer" in reason, reason
    assert not list((label_run / "labelling").rglob("*.json"))


def test_host_and_framing(client):
    h = {"X-Frustal-Token": TOKEN}
    for host in ("evil.example", "evil.example:80", "127.0.0.1.evil.example", ""):
        reason = refused(client.get("/api/state", headers={**h, "Host": host}), 421)
        assert "Host" in reason
        r = client.get("/api/state/", headers={**h, "Host": host}, follow_redirects=False)
        assert r.status_code == 421 and "evil" not in r.headers.get("location", "")
    r = client.get("/api/state/", headers=h, follow_redirects=False)
    assert r.status_code == 404 and "location" not in r.headers  # no redirect echoing the request's Host
    for path in ("/", "/api/state", "/static/app.js"):
        r = client.get(path, headers=h)
        assert r.status_code == 200
        assert r.headers["x-frame-options"] == "DENY"
        csp = r.headers["content-security-policy"]
        assert "frame-ancestors 'none'" in csp and "default-src 'none'" in csp and "script-src 'self'" in csp
    refused(client.get("/api/nothing", headers=h), 404)
    refused(client.put("/api/answer", headers=h), 405)


def test_served_hosts():
    from active.labelling.server import same_token, served_hosts

    assert served_hosts("127.0.0.1", 8000) == ("127.0.0.1:8000", "localhost:8000")
    assert served_hosts("::1", 5) == ("[::1]:5", "localhost:5", "127.0.0.1:5")
    assert served_hosts("10.0.0.2", 80) == ("10.0.0.2:80",)
    assert same_token("t0ken", b"t0ken") and not same_token("é", b"t0ken") and not same_token(None, b"x")


def test_answers_outside_their_frustum_are_refused_by_rule(client, label_run):
    h = {"X-Frustal-Token": TOKEN}
    s = client.get("/api/state", headers=h).json()["current"]
    box = client.get(f"/api/item?sample={s}", headers=h).json()["prefill"]["box"]
    ok = client.post("/api/answer", json=answer_body(s, box), headers=h)  # the prefill itself is plausible
    assert ok.status_code == 200, ok.text
    client.post("/api/undo", headers=h)
    far = 100.0 / math.dist((0, 0, 0), (box["x"], box["y"], box["z"]))  # on the ray, 100 m out
    cases = {
        "at the LiDAR origin": ({"x": 0.0, "y": 0.0, "z": 0.0}, ("in front",)),
        "20 m behind the camera": ({"x": -20.0}, ("in front",)),
        "50 m to the side": ({"y": box["y"] + 50.0}, ("frustum",)),
        "30 m under the ground": ({"z": box["z"] - 30.0}, ("frustum", "ground")),
        "60 m up": ({"z": box["z"] + 60.0}, ("frustum", "ground")),
        "3 m under the ground": ({"z": box["z"] - 3.0}, ("frustum", "ground")),
        "a 60 m long car": ({"l": 60.0}, ("size",)),
        "beyond every point": ({k: box[k] * far for k in ("x", "y", "z")}, ("distance",)),
    }
    for name, (change, rules) in cases.items():
        reason = refused(client.post("/api/answer", json=answer_body(s, {**box, **change}), headers=h))
        assert any(f"rule '{r}'" in reason for r in rules) and "off by" in reason, (name, reason)
    assert not list((label_run / "labelling").rglob("*.json"))


def raw_reply(port: int, request: bytes) -> str:
    """The whole reply to ``request`` sent as is: read until its body is complete or the server closes
    (a refusal of an unread body may end the connection with a reset right after the reply)."""
    import socket
    import time

    data = b""
    deadline = time.time() + 30
    with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
        sock.sendall(request)
        while time.time() < deadline:
            try:
                chunk = sock.recv(65536)
            except ConnectionResetError:
                break
            if not chunk:
                break
            data += chunk
            head, sep, body = data.partition(b"\r\n\r\n")
            fields = dict(line.partition(b":")[::2] for line in head.lower().split(b"\r\n")[1:])
            if sep and len(body) >= int(fields.get(b"content-length", b"0").strip() or 0):
                break
    return data.decode(errors="replace")


def test_a_body_shorter_than_its_length_is_no_server_error(label_run, tmp_path):
    """uvicorn itself: a client that sends less than its Content-Length and goes away, or announces 50 MB."""
    import socket
    import time

    port = free_port()
    log = tmp_path / "server.log"
    proc, url = start_server(label_run, port, log)
    token = url.split("token=")[1]
    try:
        head = (f"POST /api/answer HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nX-Frustal-Token: {token}\r\n"
                "Content-Type: application/json\r\nContent-Length: {n}\r\n\r\n")  # fmt: skip
        with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
            sock.sendall(head.format(n=1000).encode() + b'{"step": 0')
            sock.shutdown(socket.SHUT_WR)
            sock.recv(4096)
        reply = raw_reply(port, head.format(n=50_000_000).encode() + b"[" * 1000)
        assert reply.startswith("HTTP/1.1 413") and "more than the 1000000 bytes" in reply, reply[:300]
        with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
            sock.sendall(f"GET /api/state HTTP/1.1\r\nHost: evil.example:{port}\r\n"
                         f"X-Frustal-Token: {token}\r\n\r\n".encode())  # fmt: skip
            assert sock.recv(4096).startswith(b"HTTP/1.1 421")
        con = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        con.request("GET", "/api/state", headers={"X-Frustal-Token": token})
        assert json.loads(con.getresponse().read())["step"] == 0
        time.sleep(0.5)
        text = log.read_text(errors="replace")
        assert "Traceback" not in text and "ClientDisconnect" not in text and "ERROR" not in text, text
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)


def test_the_file_import_takes_the_same_checks(label_run):
    from active.annotators import read_answers

    desk = open_desk(label_run)
    try:
        batch = desk.state()["batch"]
        s = batch[0]
        box = prefilled(desk, s)
        calib = desk.calib(str(desk.pool.table[s]["frame_id"]))
        folder = label_run.parent / "label_2"
        folder.mkdir()
        for other in batch[1:]:
            (folder / f"{other}.txt").write_text("Background\n")
        for change, rule in (({"x": -20.0}, "in front"), ({"z": box["z"] + 60.0}, "frustum")):
            line = kitti_line("Car", VeloBox(**{**box, **change}), desk._box2d(s), calib)
            (folder / f"{s}.txt").write_text(line + "\n")
            with pytest.raises(ValueError, match=f"{s}.txt: line 1: .*rule '{rule}'"):
                read_answers(folder, desk.batch, desk.pool, desk.class_names, 2, desk.dataset.root)
        arabic = "".join(chr(0x0660 + int(c)) for c in str(s))
        (folder / f"{s}.txt").rename(folder / f"{arabic}.txt")
        with pytest.raises(ValueError, match="is not an integer"):
            read_answers(folder, desk.batch, desk.pool, desk.class_names, 2, desk.dataset.root)
        binary = label_run.parent / "answers.csv"
        binary.write_bytes(b"\xff\xfe\x00sample\x00")
        with pytest.raises(ValueError, match=f"{binary}: not UTF-8 text"):
            read_answers(binary, desk.batch, desk.pool, desk.class_names, 2, desk.dataset.root)
    finally:
        desk.run.close()


def test_the_box_stage_prefills_and_the_fit_route_fits(client, label_run):
    """The prefill comes from the shipped box stage (a yaw of its own, not the ray's 0) when it is
    installed, and /api/fit answers a box of the same size moved onto the points; a malformed box is a 400."""
    from detector.pipeline import DEFAULT_BOX_STAGE

    state = client.get("/api/state", headers={"X-Frustal-Token": TOKEN}).json()
    s = state["batch"][0]
    item = client.get(f"/api/item?sample={s}", headers={"X-Frustal-Token": TOKEN}).json()
    box = item["prefill"]["box"]
    if DEFAULT_BOX_STAGE.is_file() and item["prefill"]["class"] != "Background":
        assert item["prefill"]["box_source"] == "box stage"
    r = client.post("/api/fit", json={"sample": s, "box": box}, headers={"X-Frustal-Token": TOKEN})
    assert r.status_code == 200, r.text
    fitted = r.json()["box"]
    assert {k: fitted[k] for k in ("w", "l", "h")} == pytest.approx({k: box[k] for k in ("w", "l", "h")})
    bad = client.post("/api/fit", json={"sample": s, "box": {"x": 1}}, headers={"X-Frustal-Token": TOKEN})
    assert bad.status_code == 400 and "error" in bad.json()
