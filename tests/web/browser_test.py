#!/usr/bin/env python3
"""The web page of vlma-server in a real browser: Debian's chromium driven by chromedriver
through python3-selenium, against a real vlma-server with a small archive made here.

  browser_test.py BIN_DIR OUT_DIR

One server (authentication on, tokens made by `vlma-server token create`) and one archive
are shared by the cases, in order:
  sign-in     no token: the 401 said, the sign-in dialog; signed in with an uploader token
  empty       the page on an empty archive
  assets      the assets table against the REST answers (counts, first/last dates, states)
  asset       the asset page: map points and every placed session's trajectory drawn, the
              timeline and session list against REST (states, dates)
  session     a session's page against REST (metadata, stages, matches)
  place       a click on the map: observations with loaded thumbnails, equal to REST's
  compare     two observations compared: both images, the relative pose, the overlay map
  upload_job  a session folder uploaded from the page (its tar, SHA-256 and CRCs made there), aligned from the page, its job followed on
              the jobs page (watch stream) to completion; REST agrees
  cancel      a session re-aligned from its page, the job cancelled on the jobs page
  reader      a reader token: no upload / align / cancel controls; a call made anyway: the 403 sentence
  many        an asset of 50 (lidar-only) sessions: timeline, list, a place without images
  errors      unknown ids and addresses, an asset without sessions: messages, nothing broken
  keyboard    the map reached with Tab, a place asked with Enter
  phone       390 px wide: no page-wide horizontal scrolling on the asset, session, jobs pages
  contrast    text/background contrast >= 4.5:1 (3:1 for large text) on every page seen
Every case fails on any JavaScript console error or failed request the page logs.
Screenshots go to OUT_DIR (build/web-screenshots/). Exit 0 pass, 1 fail, 77 skip.
"""

import base64
import concurrent.futures
import hashlib
import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tarfile
import tempfile
import time
import traceback
import urllib.error
import urllib.request
import zlib

BIN = os.path.abspath(sys.argv[1] if len(sys.argv) > 1 else "build/bin")
OUT = os.path.abspath(sys.argv[2] if len(sys.argv) > 2 else "build/web-screenshots")
CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"


class Failure(Exception):
    pass


def check(cond, what):
    if not cond:
        raise Failure(what)


def log(msg):
    print(f"[web] {msg}", flush=True)


# ------------------------------------------------------------------ fixtures

def simulated(name, *args):
    """vlma-sim output, made once per build tree (deterministic) under BIN/../test-data, in a
    folder named by `name` and the options."""
    root = os.path.join(os.path.dirname(BIN), "test-data")
    name += "-" + hashlib.sha1(" ".join(args).encode()).hexdigest()[:8]
    path = os.path.join(root, name)
    if not os.path.isdir(path):
        os.makedirs(root, exist_ok=True)
        tmp = tempfile.mkdtemp(prefix=name + ".", dir=root)
        r = subprocess.run([f"{BIN}/vlma-sim", "--out", tmp, *args], capture_output=True, text=True)
        check(r.returncode == 0, f"vlma-sim {' '.join(args)}: {r.stderr[-2000:]}")
        try:
            os.rename(tmp, path)
        except OSError:  # made meanwhile by another run
            shutil.rmtree(tmp, ignore_errors=True)
    return path


class Server:
    """vlma-server on ephemeral loopback ports with its own data directory, authentication on
    (the default) and no --allowed-origin: the page's requests are same-origin. Tokens of each
    role are made first with `vlma-server token create` (the secret is its last stdout line)."""

    ROLES = ("admin", "uploader", "reader")

    def __init__(self, data_dir):
        os.makedirs(data_dir, exist_ok=True)
        self.tokens = {role: self.make_token(data_dir, role, f"web-{role}-{os.getpid()}") for role in self.ROLES}
        self.proc = subprocess.Popen([f"{BIN}/vlma-server", "--data-dir", data_dir, "--grpc", "127.0.0.1:0",
                                      "--http", "127.0.0.1:0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        line = self.proc.stdout.readline()
        while line and not re.search(r"listening grpc=\S+ http=\S+", line):  # warnings come first
            line = self.proc.stdout.readline()
        m = re.search(r"listening grpc=(\S+) http=(\S+)", line)
        check(m is not None, f"vlma-server did not start: {line}{self.proc.stdout.read() if self.proc.poll() is not None else ''}")
        self.grpc, self.http = m.group(1), m.group(2)
        self.url = f"http://{self.http}"
        # The server's log is drained so that it never blocks on a full pipe.
        import threading
        threading.Thread(target=lambda: [None for _ in self.proc.stdout], daemon=True).start()

    @staticmethod
    def make_token(data_dir, role, name):
        r = subprocess.run([f"{BIN}/vlma-server", "token", "create", "--data-dir", data_dir, "--role", role, "--name", name],
                           capture_output=True, text=True, timeout=60)
        check(r.returncode == 0, f"vlma-server token create --role {role}: exit {r.returncode}: {r.stderr[-1000:]}")
        lines = r.stdout.strip().splitlines()
        check(lines and lines[-1].startswith("vlma_"), f"token create printed no secret: {r.stdout!r}")
        return lines[-1]

    def request(self, path, body=None, method=None, token="admin"):
        """(HTTP status, parsed JSON reply) of one REST call as `token`'s role (None: no token)."""
        req = urllib.request.Request(self.url + path, method=method or ("POST" if body is not None else "GET"),
                                     data=None if body is None else json.dumps(body).encode())
        if body is not None:
            req.add_header("Content-Type", "application/json")
        if token:
            req.add_header("Authorization", f"Bearer {self.tokens[token]}")
        try:
            with urllib.request.urlopen(req, timeout=300) as r:
                return r.status, json.loads(r.read() or b"{}")
        except urllib.error.HTTPError as e:
            text = e.read()
            try:
                return e.code, json.loads(text)
            except ValueError:
                return e.code, {"message": text[:500].decode(errors="replace")}

    def rest(self, path, body=None, method=None, token="admin"):
        code, reply = self.request(path, body, method, token)
        if code != 200:
            raise Failure(f"REST {path}: HTTP {code} {reply}")
        return reply

    def upload(self, session_dir, asset, name, chunk=1 << 20):
        """The session folder as a ustar, uploaded with the REST calls every client makes
        (BeginUpload, UploadChunk with CRC-32, CommitUpload); returns the session id."""
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w", format=tarfile.USTAR_FORMAT) as t:
            for root, dirs, files in os.walk(session_dir):
                dirs.sort()
                for f in sorted(files):
                    full = os.path.join(root, f)
                    t.add(full, arcname=os.path.relpath(full, session_dir), recursive=False)
        data = buf.getvalue()
        up = self.rest("/v1/uploads", {"asset": asset, "sessionName": name, "totalBytes": str(len(data)),
                                       "sha256": hashlib.sha256(data).hexdigest()})
        for offset in range(0, len(data), chunk):
            piece = data[offset:offset + chunk]
            self.rest(f"/v1/uploads/{up['uploadId']}/chunks",
                      {"offset": str(offset), "data": base64.b64encode(piece).decode(), "crc32": zlib.crc32(piece)})
        return int(self.rest(f"/v1/uploads/{up['uploadId']}:commit", {})["sessionId"])

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def many_sessions(template, count, work):
    """`count` copies of a lidar-only session, a month apart (capture_date in metadata.yaml)."""
    dirs = []
    for k in range(count):
        d = os.path.join(work, f"many_{k:02d}")
        shutil.copytree(template, d)
        meta = os.path.join(d, "metadata.yaml")
        text = open(meta).read()
        year, month = 2021 + k // 12, k % 12 + 1
        text = re.sub(r"capture_date:.*", f"capture_date: {year}-{month:02d}-15", text)
        open(meta, "w").write(text)
        dirs.append(d)
    return dirs


# ------------------------------------------------------------------ the browser

class Browser:
    def __init__(self, base_url, profile):
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
        options = webdriver.ChromeOptions()
        options.binary_location = CHROMIUM
        for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--disable-dev-shm-usage", f"--user-data-dir={profile}"):
            options.add_argument(a)
        options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
        self.d = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
        self.base = base_url
        self.shots = []
        self.viewport(1280, 800)

    def sign_in(self, token):
        """Signs in with the page's dialog (signing out first); the view then reloads."""
        from selenium.webdriver.common.by import By
        if self.js("return document.getElementById('signout') !== null"):
            self.click("#signout")  # the view reloads without a token: its 401 opens the dialog
            self.wait("the sign-in dialog after signing out", lambda: self.js("return document.getElementById('signin').open"))
            self.check_console(allowed=r"/v1/.* 401")
        if not self.js("return document.getElementById('signin').open"):
            self.click("#signin-open")
        field = self.d.find_element(By.ID, "signin-token")
        field.clear()
        field.send_keys(token)
        self.js("const m = document.getElementById('main'); if (m) m.removeAttribute('data-ready')")
        self.click("#signin-submit")
        check(self.js("return sessionStorage.getItem('vlma.token')") == token, "the token is kept in the tab's sessionStorage")
        check(self.js("return localStorage.length") == 0, "nothing is kept beyond the tab (localStorage is empty)")
        # The signed-out view's other requests may still have been refused (401) meanwhile.
        return self.wait_ready(allowed=r"/v1/.* 401")

    def viewport(self, width, height, mobile=False):
        self.d.execute_cdp_cmd("Emulation.setDeviceMetricsOverride",
                               {"width": width, "height": height, "deviceScaleFactor": 2 if mobile else 1, "mobile": mobile})

    def js(self, script, *args):
        return self.d.execute_script(script, *args)

    def open(self, fragment, expect_error=False):
        """Goes to a view (a fragment change re-renders in place; the same address reloads)."""
        url = f"{self.base}/#{fragment}"
        self.js("const m = document.getElementById('main'); if (m) m.removeAttribute('data-ready')")
        if self.d.current_url == url:
            self.d.refresh()
        else:
            self.d.get(url)
        return self.wait_ready(expect_error=expect_error)

    def wait(self, what, fn, timeout=120):
        deadline = time.time() + timeout
        while time.time() < deadline:
            v = fn()
            if v:
                return v
            time.sleep(0.2)
        raise Failure(f"timed out waiting for {what}")

    def wait_ready(self, view=None, expect_error=False, allowed=None):
        def ready():
            st = self.js("const m = document.getElementById('main'); return m ? [m.dataset.ready, m.dataset.view, m.innerText.slice(0, 300)] : null")
            return st if st and st[0] in ("true", "error") and (view is None or st[1] == view) else None
        st = self.wait(f"the {view or 'page'} to be ready", ready)
        if expect_error:
            return st
        check(st[0] == "true", f"the page shows an error: {st[2]}")
        self.check_console(allowed)
        widths = self.js("const e = document.documentElement; return [e.scrollWidth, e.clientWidth]")
        check(widths[0] <= widths[1], f"the {st[1]} page is {widths[0]} px wide in a {widths[1]} px window (horizontal scrolling)")
        return st

    def wait_map(self, canvas_id="map", trajectories=None):
        def drawn():
            d = self.js("const c = document.getElementById(arguments[0]); return c ? Object.assign({}, c.dataset) : null", canvas_id)
            if not d or d.get("ready") != "true" or int(d.get("pointsDrawn", "0")) <= 0:
                return None
            if trajectories is not None and int(d.get("trajectoriesDrawn", "-1")) != trajectories:
                return None
            return d
        return self.wait(f"map #{canvas_id} drawn (points and {trajectories} trajectories)", drawn)

    def check_console(self, allowed=None):
        """Fails on any console error (script errors, failed requests) but those matching the
        regular expression `allowed` (a request a case makes fail on purpose)."""
        errors = [e for e in self.d.get_log("browser") if e["level"] in ("SEVERE", "ERROR")]
        unexpected = [e for e in errors if not (allowed and re.search(allowed, e["message"]))]
        check(not unexpected, "JavaScript console errors:\n" + "\n".join(e["message"][:400] for e in unexpected))
        return errors

    def shot(self, name, full=False):
        path = os.path.join(OUT, name + ".png")
        if full:
            height = self.js("return Math.min(4000, document.documentElement.scrollHeight)")
            width = self.js("return window.innerWidth")
            self.viewport(width, height)
            time.sleep(0.8)
            self.d.save_screenshot(path)
            self.viewport(width, 800)
        else:
            self.d.save_screenshot(path)
        self.shots.append(path)
        log(f"screenshot {path}")

    def click(self, css, timeout=20):
        """Clicks the element `css` selects. Lists the page re-renders while a job runs (the
        jobs table) replace their rows between finding and clicking: found again then, as a
        person's second click would, until `timeout` s."""
        from selenium.common.exceptions import NoSuchElementException, StaleElementReferenceException
        from selenium.webdriver.common.by import By
        deadline = time.time() + timeout
        while True:
            try:
                el = self.d.find_element(By.CSS_SELECTOR, css)
                self.js("arguments[0].scrollIntoView({block: 'center'})", el)
                el.click()
                return el
            except (NoSuchElementException, StaleElementReferenceException):
                if time.time() > deadline:
                    raise
                time.sleep(0.2)

    def click_map(self, canvas_id, x, y):
        """Clicks the asset-frame point (x, y) on a map canvas (its data-view: cx, cy, px/m)."""
        from selenium.webdriver.common.action_chains import ActionChains
        from selenium.webdriver.common.by import By
        canvas = self.d.find_element(By.ID, canvas_id)
        self.js("arguments[0].scrollIntoView({block: 'center'})", canvas)
        cx, cy, scale = map(float, canvas.get_attribute("data-view").split(","))
        dx, dy = (x - cx) * scale, -(y - cy) * scale
        w, h = canvas.size["width"], canvas.size["height"]
        check(abs(dx) < w / 2 - 2 and abs(dy) < h / 2 - 2, f"({x:.1f}, {y:.1f}) is outside the map view")
        ActionChains(self.d).move_to_element_with_offset(canvas, int(dx), int(dy)).click().perform()

    def quit(self):
        self.d.quit()


# JS: text elements whose contrast with their background is below WCAG AA.
CONTRAST_JS = r"""
const lum = (c) => { const v = c.map((x) => { x /= 255; return x <= 0.03928 ? x / 12.92 : ((x + 0.055) / 1.055) ** 2.4; });
  return 0.2126 * v[0] + 0.7152 * v[1] + 0.0722 * v[2]; };
const rgba = (s) => { const m = s.match(/[\d.]+/g) || []; return m.map(Number).concat([1]).slice(0, 4); };
const background = (el) => { for (let e = el; e; e = e.parentElement) { const c = rgba(getComputedStyle(e).backgroundColor);
  if (c[3] > 0.5) return c; } return [255, 255, 255, 1]; };
const bad = [];
const walker = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT);
for (let n = walker.nextNode(); n; n = walker.nextNode()) {
  const el = n.parentElement;
  if (!n.textContent.trim() || !el || !el.offsetParent && getComputedStyle(el).position !== 'fixed') continue;
  const st = getComputedStyle(el);
  if (st.visibility === 'hidden' || Number(st.opacity) < 0.6 || el.closest('[aria-hidden="true"],[disabled],.disabled,option')) continue;
  const fg = rgba(st.color), bg = background(el);
  const [l1, l2] = [lum(fg), lum(bg)].sort((a, b) => b - a);
  const ratio = (l1 + 0.05) / (l2 + 0.05);
  const size = parseFloat(st.fontSize), bold = Number(st.fontWeight) >= 700;
  const need = size >= 24 || (bold && size >= 18.66) ? 3 : 4.5;
  if (ratio < need) bad.push(`${ratio.toFixed(2)} < ${need}: "${n.textContent.trim().slice(0, 40)}" (${st.color} on rgb(${bg.slice(0, 3)}))`);
}
return bad.slice(0, 20);
"""


# ------------------------------------------------------------------ the cases

def text(b, css):
    return b.js("const e = document.querySelector(arguments[0]); return e ? e.textContent.trim() : null", css)


def states_of(sessions):
    names = {"SESSION_STATE_ROOT": "root", "SESSION_STATE_ALIGNED": "aligned", "SESSION_STATE_PENDING": "pending",
             "SESSION_STATE_NO_OVERLAP": "no_overlap", "SESSION_STATE_FAILED": "failed"}
    counts = {}
    for s in sessions:
        counts[names[s["state"]]] = counts.get(names[s["state"]], 0) + 1
    return counts


def list_sessions(srv, asset):
    return srv.rest(f"/v1/assets/{asset}/sessions?pageSize=1000")["sessions"]


def case_assets(b, srv):
    b.open("/")
    for a in srv.rest("/v1/assets")["assets"]:
        sessions = list_sessions(srv, a["name"])
        row = f'tr[data-asset="{a["name"]}"]'
        check(text(b, f"{row} [data-field=sessions]") == str(len(sessions)), f"{a['name']}: session count")
        dates = sorted(s["captureTime"][:10] for s in sessions) or ["—"]
        check(text(b, f"{row} [data-field=first]") == dates[0], f"{a['name']}: first inspection")
        check(text(b, f"{row} [data-field=last]") == dates[-1], f"{a['name']}: last inspection")
        shown = b.js("return Object.fromEntries([...document.querySelectorAll(arguments[0] + ' [data-field=states] [data-state]')]"
                     ".map((e) => [e.dataset.state, Number(e.dataset.count)]))", row)
        check(shown == states_of(sessions), f"{a['name']}: state counts {shown} vs REST {states_of(sessions)}")
    b.shot("02-assets")


def check_asset_page(b, srv, asset, shot):
    sessions = list_sessions(srv, asset)
    placed = [s for s in sessions if s["state"] in ("SESSION_STATE_ROOT", "SESSION_STATE_ALIGNED")]
    b.open(f"/assets/{asset}")
    d = b.wait_map("map", trajectories=len(placed))
    marks = b.js("return [...document.querySelectorAll('#timeline .tl-mark')].map((e) => [e.dataset.session, e.dataset.state, e.dataset.date])")
    rest = {s["sessionId"]: s for s in sessions}
    check(len(marks) == len(sessions), f"{asset}: {len(marks)} timeline marks for {len(sessions)} sessions")
    for sid, state, date in marks:
        s = rest[sid]
        check(state == states_of([s]).popitem()[0], f"session {sid}: timeline state {state} vs {s['state']}")
        check(date == s["captureTime"][:10], f"session {sid}: timeline date {date} vs {s['captureTime']}")
    rows = b.js("return [...document.querySelectorAll('#session-list li')].map((e) => [e.dataset.session, e.querySelector('[data-field=date]').textContent])")
    check([r[0] for r in rows] == [s["sessionId"] for s in sessions], "the session list follows ListSessions' order")
    check(all(date == rest[sid]["captureTime"][:10] for sid, date in rows), "session list dates")
    check(text(b, "#asset-facts [data-field=sessions]").startswith(str(len(sessions))), "asset header session count")
    # The trajectories really are on the canvas: pixels in each placed session's colour.
    colours = b.js("return [...document.querySelectorAll('#session-list li')].filter((li) => li.querySelector('input:checked'))"
                   ".map((li) => getComputedStyle(li.querySelector('.swatch')).backgroundColor)")
    counts = b.js("""const c = document.getElementById('map'), g = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
      return arguments[0].map((s) => { const [r, gg, bb] = s.match(/\\d+/g).map(Number); let n = 0;
        for (let i = 0; i < g.length; i += 4) if (Math.abs(g[i] - r) + Math.abs(g[i + 1] - gg) + Math.abs(g[i + 2] - bb) < 12) n++;
        return n; });""", colours)
    check(len(counts) == len(placed) and all(n > 20 for n in counts), f"trajectory pixels per placed session: {counts}")
    log(f"{asset}: {d['pointsDrawn']} points at level {d['level']} drawn in {d.get('drawMs')} ms, {d['trajectoriesDrawn']} trajectories, "
        f"{len(marks)} timeline marks; trajectory pixels {counts}")
    b.shot(shot)
    return sessions


def case_session(b, srv, sid):
    b.click(f'#session-list li[data-session="{sid}"] a.session-link')
    b.wait_ready("session")
    s = srv.rest(f"/v1/sessions/{sid}")
    a = srv.rest(f"/v1/sessions/{sid}/alignment")
    check(text(b, "[data-field=poses]") == f"{s['poseCount']:,}", "poses")
    check(text(b, "[data-field=scans]") == f"{s['scanCount']:,}", "scans")
    check(text(b, "[data-field=images]") == f"{s['imageCount']:,}", "images")
    check(text(b, "#alignment-report [data-field=accepted]") == f"{a['quality']['acceptedMatches']:,}", "accepted matches")
    stages = b.js("return [...document.querySelectorAll('#stages tr[data-stage]')].map((e) => e.dataset.stage)")
    check(stages == [st["name"] for st in a["stages"]], f"stages {stages} vs {[st['name'] for st in a['stages']]}")
    verdicts = b.js("return [...document.querySelectorAll('#verdicts [data-verdict]')].reduce((n, e) => n + Number(e.dataset.count), 0)")
    check(verdicts == len(a["matches"]), f"verdict counts add up to {verdicts}, REST has {len(a['matches'])} matches")
    b.shot("04-session", full=True)


def case_place(b, srv, asset, sid):
    traj = srv.rest(f"/v1/sessions/{sid}/trajectory?frame=asset")["samples"]
    p = traj[len(traj) // 2]["pose"]
    b.open(f"/assets/{asset}")
    b.wait_map("map")
    b.click_map("map", p["x"], p["y"])
    b.wait("observations", lambda: b.js("return document.querySelector('#observations, #no-observations') !== null"))
    coords = b.js("return Object.assign({}, document.getElementById('place-coords').dataset)")
    reply = srv.rest(f"/v1/assets/{asset}/observations?x={coords['x']}&y={coords['y']}&z={coords['z']}&radiusM={coords['radius']}")
    want = [(o["sessionId"], o["captureTime"][:10]) for o in reply.get("observations", [])]
    shown = b.js("return [...document.querySelectorAll('#observations li')].map((e) => [e.dataset.session, e.querySelector('[data-field=date]').textContent])")
    check([tuple(x) for x in shown] == want, f"observations on the page {shown} vs REST {want}")
    check(len(want) >= 2, f"a place on session {sid}'s path is seen by >= 2 sessions: {want}")
    b.wait("thumbnails", lambda: b.js("const i = [...document.querySelectorAll('#observations img')];"
                                      "return i.length > 0 && i.every((x) => x.complete && x.naturalWidth > 0)"))
    check(b.js("return document.querySelectorAll('#observations img').length") == len(want), "one thumbnail per observation")
    check(b.js("return location.hash.includes('place=')"), "the place is in the address (a link to it)")
    b.check_console()
    b.shot("05-place")
    return [o[0] for o in want]


def case_compare(b, srv, ids):
    for sid in ids[:2]:
        b.click(f"#cmp-{sid}")
    b.click("#compare-selected")
    b.wait_ready("compare")
    b.wait("both images", lambda: b.js("const i = [...document.querySelectorAll('.compare img')];"
                                       "return i.length === 2 && i.every((x) => x.complete && x.naturalWidth > 0)"))
    rel = text(b, "#relative-pose [data-field=camera]")
    check(rel and " m (" in rel and "rotation" in rel, f"relative pose shown: {rel}")
    b.wait_map("compare-map", trajectories=2)
    b.check_console()
    b.shot("06-compare")


def case_upload_job(b, srv, asset, session_dir):
    before = {s["sessionId"] for s in list_sessions(srv, asset)}
    b.open(f"/assets/{asset}")
    from selenium.webdriver.common.by import By
    # The session folder itself: the page builds the ustar, its SHA-256 and the chunks' CRC-32.
    b.d.find_element(By.ID, "upload-folder").send_keys(session_dir)
    b.wait("the name guessed from the folder", lambda: b.js("return document.getElementById('upload-name').value") == "session_2")
    name = b.d.find_element(By.ID, "upload-name")
    name.clear()
    name.send_keys("visit-2")
    b.click("#upload-start")
    b.wait("the upload to be archived", lambda: b.js("return document.getElementById('upload-done') !== null || document.querySelector('#upload-status .error') !== null"), 300)
    check(b.js("return document.getElementById('upload-done') !== null"), f"upload failed: {text(b, '#upload-status')}")
    new = [s for s in list_sessions(srv, asset) if s["sessionId"] not in before]
    check(len(new) == 1 and new[0]["name"] == "visit-2", f"REST lists the uploaded session: {new}")
    sid = new[0]["sessionId"]
    b.click("#upload-align")
    b.wait_ready("session")
    job_id = b.wait("the job in the address", lambda: b.js("const m = location.hash.match(/job=(\\d+)/); return m && m[1]"))
    b.open(f"/jobs?job={job_id}")
    seen = []

    def progress():
        row = b.js("const r = document.querySelector(`#jobs-table tr[data-job='${arguments[0]}']`);"
                   "return r ? [r.dataset.state, r.querySelector('[data-field=progress]').textContent] : null", job_id)
        if row and (not seen or seen[-1] != row):
            seen.append(row)
            if len(seen) == 2:
                b.shot("07-job-running")
        return row and row[0] == "JOB_STATE_SUCCEEDED" and b.js("return document.getElementById('followed-done') !== null")
    b.wait(f"job {job_id} to succeed on the jobs page", progress, 600)
    log(f"job {job_id} as the page showed it: {seen}")
    check(any(st == "JOB_STATE_RUNNING" for st, _ in seen), "the page showed the job running before it finished")
    check(len(seen) >= 3, f"live progress: the row changed {len(seen)} times")
    job = srv.rest(f"/v1/jobs/{job_id}")
    check(job["state"] == "JOB_STATE_SUCCEEDED", f"REST: job {job}")
    check(srv.rest(f"/v1/sessions/{sid}")["state"] == "SESSION_STATE_ALIGNED", "REST: the uploaded session is aligned")
    b.check_console()
    b.shot("08-jobs")


def case_lidar_only_place(b, srv, asset):
    """A place on an asset of lidar-only sessions: the observation says there is no image."""
    root = next(s for s in list_sessions(srv, asset) if s["state"] == "SESSION_STATE_ROOT")
    p = srv.rest(f"/v1/sessions/{root['sessionId']}/trajectory?frame=asset")["samples"][0]["pose"]
    b.click_map("map", p["x"], p["y"])
    b.wait("observations", lambda: b.js("return document.querySelector('#observations, #no-observations') !== null"))
    shown = b.js("return [...document.querySelectorAll('#observations li')].map((e) => [e.dataset.session, e.querySelector('.thumb-none') !== null])")
    check([root["sessionId"], True] in shown, f"the lidar-only root is listed without an image: {shown}")
    b.check_console()
    b.shot("12-many-place")


def case_errors(b, srv):
    """Unknown ids and addresses: a sentence for people, nothing broken."""
    st = b.open("/sessions/999999", expect_error=True)
    check(st[0] == "error" and "not found" in st[2].lower() and "999999" in st[2], f"an unknown session is said so: {st[2]}")
    errors = b.check_console(allowed=r"/v1/sessions/999999 .*404")
    check(len(errors) >= 1, "the 404 of the unknown session was requested (and is the only console error)")
    b.shot("13-unknown-session")
    st = b.open("/nowhere/at/all")
    check("Page not found" in st[2], f"an unknown address: {st[2]}")
    st = b.open("/assets/empty-asset")
    check(b.js("return document.getElementById('no-sessions') !== null"), "an asset without sessions says so")
    b.wait("the empty map's note", lambda: "No map points yet" in (text(b, "#map-note") or ""))
    b.check_console()


def case_sign_in(b, srv):
    """A tab without a token: the server answers 401, the page says so and opens the sign-in
    dialog; signed in with the uploader token, the page loads."""
    st = b.open("/", expect_error=True)
    check(st[0] == "error" and "sign in" in st[2].lower(), f"without a token the page asks to sign in: {st[2]}")
    b.wait("the sign-in dialog", lambda: b.js("return document.getElementById('signin').open"))
    why = text(b, "#signin-why")
    check("sign in" in why.lower() and "token" in why.lower(), f"the dialog says why: {why}")
    errors = b.check_console(allowed=r"/v1/.* 401")
    check(errors, "the page's request without a token was refused (401)")
    b.shot("00-sign-in")
    b.sign_in(srv.tokens["uploader"])
    b.wait("the signed-in name", lambda: "(uploader)" in (text(b, "#signed-in") or ""))
    b.check_console()


def case_reader(b, srv, asset, sid):
    """A reader token: no upload, align or cancel controls; a call made anyway gets the
    server's 403 as a sentence and the offer to sign in with another token."""
    b.sign_in(srv.tokens["reader"])
    b.wait("the signed-in name", lambda: "(reader)" in (text(b, "#signed-in") or ""))
    b.open(f"/assets/{asset}")
    b.wait_map("map")
    check(b.js("return document.getElementById('upload-folder') === null && document.getElementById('upload-not-allowed') !== null"),
          "a reader sees no upload form, and why")
    check("reader" in text(b, "#upload-not-allowed"), f"the note names the role: {text(b, '#upload-not-allowed')}")
    b.shot("15-reader-asset")
    b.open(f"/sessions/{sid}")
    check(b.js("return document.getElementById('align') === null && document.getElementById('align-not-allowed') !== null"),
          "a reader sees no align button, and why")
    check(b.js("return document.querySelector('#session-jobs button') === null"), "a reader sees no cancel button on the session page")
    b.open("/jobs")
    check(b.js("return document.querySelector('#jobs-table button[data-cancel]') === null && document.getElementById('cancel-not-allowed') !== null"),
          "a reader sees no cancel buttons on the jobs page, and why")
    msg = b.d.execute_async_script("""const [sid, done] = arguments;
      import('/web/js/api.js').then(async (api) => {
        try { await api.post(`/v1/sessions/${sid}:align`, {}); done('the server let a reader align'); }
        catch (e) { done(api.describeError(e)); } });""", sid)
    check("not allowed" in msg and "role" in msg, f"a reader's align is refused with a sentence: {msg}")
    b.wait("the offer to sign in with another token", lambda: b.js("return document.getElementById('signin').open"))
    check(text(b, "#signin-why") == msg, f"the dialog shows the refusal: {text(b, '#signin-why')}")
    b.check_console(allowed=r":align .*403")
    b.shot("16-reader-refused")
    b.click("#signin-cancel")
    b.sign_in(srv.tokens["uploader"])


def case_cancel(b, srv, sid):
    """Re-align a session from its page, cancel the job from the jobs page: REST agrees, and
    the session keeps its alignment."""
    before = srv.rest(f"/v1/sessions/{sid}/alignment")
    b.open(f"/sessions/{sid}")
    b.click("#align")
    job_id = b.wait("the new job in the address", lambda: b.js("const m = location.hash.match(/job=(\\d+)/); return m && m[1]"))
    b.open(f"/jobs?job={job_id}")
    b.click(f"#jobs-table button[data-cancel='{job_id}']")
    b.wait(f"job {job_id} cancelled on the page", lambda: b.js(
        "const r = document.querySelector(`#jobs-table tr[data-job='${arguments[0]}']`); return r && r.dataset.state === 'JOB_STATE_CANCELLED'", job_id), 600)
    check(srv.rest(f"/v1/jobs/{job_id}")["state"] == "JOB_STATE_CANCELLED", "REST: the job is cancelled")
    after = srv.rest(f"/v1/sessions/{sid}/alignment")
    check(after["jobId"] == before["jobId"], "the cancelled job left the stored alignment as it was")
    b.check_console()
    b.shot("14-job-cancelled")


def case_keyboard(b, asset):
    from selenium.webdriver.common.keys import Keys
    b.open(f"/assets/{asset}")
    b.d.refresh()  # Tab then starts at the top of the document, as for a fresh visit
    b.wait_ready("asset")
    b.wait_map("map")
    body = b.d.switch_to.active_element
    reached = []
    for _ in range(40):
        body.send_keys(Keys.TAB)
        body = b.d.switch_to.active_element
        reached.append(body.get_attribute("id") or body.tag_name)
        if reached[-1] == "map":
            break
    check(reached[0] == "skip", f"the first Tab stop is the skip link: {reached[:3]}")
    check(reached[-1] == "map", f"the map is reachable with Tab: {reached}")
    body.send_keys(Keys.ENTER)
    b.wait("the place panel after Enter", lambda: b.js("return document.querySelector('#observations, #no-observations') !== null"))
    b.check_console()


def case_phone(b, srv, asset, sid):
    b.viewport(390, 844, mobile=True)
    try:
        for fragment, shot in ((f"/assets/{asset}", "09-phone-asset"), (f"/sessions/{sid}", "10-phone-session"), ("/jobs", None), ("/", None)):
            b.open(fragment)
            if fragment.startswith("/assets"):
                b.wait_map("map")
            width = b.js("return document.documentElement.scrollWidth")
            check(width <= 390, f"{fragment} is {width} px wide on a 390 px phone")
            if shot:
                b.shot(shot)
    finally:
        b.viewport(1280, 800)


def case_contrast(b, fragments):
    for fragment in fragments:
        b.open(fragment)
        bad = b.js(CONTRAST_JS)
        check(not bad, f"{fragment}: low-contrast text:\n" + "\n".join(bad))


def fixtures():
    bridge = simulated("web-bridge", "--scene", "bridge", "--seed", "11", "--sessions", "3", "--duration", "8")
    lidar = simulated("web-lidar", "--scene", "lab", "--seed", "5", "--sessions", "1", "--duration", "2",
                      "--lidar-rate", "5", "--no-images")
    return bridge, lidar


def build_archive(srv, bridge, lidar, work, t0):
    """Asset 'bridge': visit-0 (root), visit-1 (aligned by the CLI); asset 'many': 50 lidar-only
    sessions (the first is the root). Returns the bridge's session ids."""
    srv.rest("/v1/assets", {"name": "bridge", "displayName": "Bridge B-11", "description": "Simulated inspections of a bridge (vlma-sim)"})
    srv.rest("/v1/assets", {"name": "empty-asset"})
    ids = [srv.upload(os.path.join(bridge, f"session_{k}"), "bridge", f"visit-{k}") for k in (0, 1)]
    srv.rest(f"/v1/sessions/{ids[1]}:align", {})
    log(f"uploaded and queued the alignment after {time.time() - t0:.0f} s")
    srv.rest("/v1/assets", {"name": "many", "displayName": "Fifty visits"})
    copies = many_sessions(os.path.join(lidar, "session_0"), 50, work)
    srv.upload(copies[0], "many", "m00")  # the root, first
    with concurrent.futures.ThreadPoolExecutor(3) as pool:
        list(pool.map(lambda k: srv.upload(copies[k], "many", f"m{k:02d}"), range(1, len(copies))))
    log(f"50 sessions of 'many' uploaded after {time.time() - t0:.0f} s")
    job = srv.rest(f"/v1/jobs?sessionId={ids[1]}")["jobs"][0]["jobId"]
    deadline = time.time() + 900
    while srv.rest(f"/v1/jobs/{job}")["state"] in ("JOB_STATE_QUEUED", "JOB_STATE_RUNNING") and time.time() < deadline:
        time.sleep(0.5)
    check(srv.rest(f"/v1/sessions/{ids[1]}")["state"] == "SESSION_STATE_ALIGNED", "visit-1 aligned")
    return [str(i) for i in ids]


def run_cases(b, srv, ids, bridge, only=None):
    cases = [
        ("assets", lambda: case_assets(b, srv)),
        ("asset", lambda: check_asset_page(b, srv, "bridge", "03-asset")),
        ("session", lambda: case_session(b, srv, ids[1])),
        ("place+compare", lambda: case_compare(b, srv, case_place(b, srv, "bridge", ids[1]))),
        ("upload+job", lambda: (case_upload_job(b, srv, "bridge", os.path.join(bridge, "session_2")),
                                check_asset_page(b, srv, "bridge", "03-asset-after-upload"))),
        ("cancel", lambda: case_cancel(b, srv, ids[1])),
        ("reader", lambda: case_reader(b, srv, "bridge", ids[1])),
        ("many", lambda: (check_asset_page(b, srv, "many", "11-many"), case_lidar_only_place(b, srv, "many"))),
        ("errors", lambda: case_errors(b, srv)),
        ("keyboard", lambda: case_keyboard(b, "bridge")),
        ("phone", lambda: case_phone(b, srv, "bridge", ids[1])),
        ("contrast", lambda: case_contrast(b, ["/", "/assets/bridge", f"/sessions/{ids[1]}", "/jobs", "/assets/many"])),
    ]
    for name, fn in cases:
        if only is None or name in only:
            t = time.time()
            fn()
            log(f"{name}: passed in {time.time() - t:.1f} s")


def main():
    for tool in (f"{BIN}/vlma-server", f"{BIN}/vlma", f"{BIN}/vlma-sim", CHROMIUM, CHROMEDRIVER):
        if not os.access(tool, os.X_OK):
            print(f"SKIP: {tool} is missing (scripts/setup.sh installs chromium and chromium-driver)", flush=True)
            return 77
    try:
        import selenium  # noqa: F401  (Debian's python3-selenium)
    except ImportError:
        print(f"SKIP: {sys.executable} has no selenium (Debian package python3-selenium)", flush=True)
        return 77
    os.makedirs(OUT, exist_ok=True)
    # Developers: VLMA_WEB_WORK=DIR keeps the archive in DIR and reuses it on the next run;
    # VLMA_WEB_CASES=a,b runs only those cases.
    keep = os.environ.get("VLMA_WEB_WORK", "")
    work = keep or tempfile.mkdtemp(prefix="vlma_web_")
    only = set(filter(None, os.environ.get("VLMA_WEB_CASES", "").split(","))) or None
    reuse = bool(keep) and os.path.exists(os.path.join(work, "archive-ready"))
    t0 = time.time()
    srv = b = None
    try:
        bridge, lidar = fixtures()
        srv = Server(os.path.join(work, "data"))
        b = Browser(srv.url, os.path.join(work, "chromium-profile"))
        case_sign_in(b, srv)
        if reuse:
            ids = [s["sessionId"] for s in list_sessions(srv, "bridge")][:2]
        else:
            log("empty archive")
            b.open("/")
            check(b.js("return document.getElementById('no-assets') !== null"), "the empty archive is said so")
            b.shot("01-empty")
            ids = build_archive(srv, bridge, lidar, work, t0)
            if keep:
                open(os.path.join(work, "archive-ready"), "w").close()
        log(f"archive ready after {time.time() - t0:.0f} s")
        run_cases(b, srv, ids, bridge, only)
    except Exception as f:  # noqa: BLE001 - a check that failed, or the test itself
        print(f"FAIL: {f}" if isinstance(f, Failure) else f"FAIL: {traceback.format_exc()}", flush=True)
        if b:
            try:
                b.shot("failure")
            except Exception:  # noqa: BLE001 - the failure itself is what matters
                pass
        return 1
    finally:
        if b:
            b.quit()
        if srv:
            srv.stop()
        if not keep:
            shutil.rmtree(work, ignore_errors=True)
    log(f"passed in {time.time() - t0:.0f} s; screenshots in {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
