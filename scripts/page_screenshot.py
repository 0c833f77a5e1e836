#!/usr/bin/env python3
"""Saves a screenshot of a vlma-server page once it has loaded (its map drawn, if it has one),
with Debian's chromium + chromedriver through python3-selenium (run with /usr/bin/python3).

  page_screenshot.py URL OUT.png [--width 1280] [--height 800] [--token-file F]

Exit status: 0 saved, 1 the page did not load (or showed an error), 77 no browser here.
"""
import argparse
import os
import shutil
import sys
import tempfile
import time


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("url")
    ap.add_argument("out")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=800)
    ap.add_argument("--token-file", help="access token for servers with authentication")
    ap.add_argument("--timeout", type=float, default=120)
    args = ap.parse_args()
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        print("page_screenshot: python3-selenium is not installed", file=sys.stderr)
        return 77
    if not (os.access("/usr/bin/chromium", os.X_OK) and os.access("/usr/bin/chromedriver", os.X_OK)):
        print("page_screenshot: chromium / chromedriver are not installed", file=sys.stderr)
        return 77
    profile = tempfile.mkdtemp(prefix="vlma_shot_")
    options = webdriver.ChromeOptions()
    options.binary_location = "/usr/bin/chromium"
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
              "--disable-background-networking", "--disable-component-update", "--disable-sync",
              "--disable-dev-shm-usage", f"--user-data-dir={profile}"):
        options.add_argument(a)
    driver = webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=options)
    try:
        driver.execute_cdp_cmd("Emulation.setDeviceMetricsOverride",
                               {"width": args.width, "height": args.height, "deviceScaleFactor": 1, "mobile": False})
        if args.token_file:
            origin = args.url.split("#")[0].rstrip("/")
            driver.get(origin + "/web/icon.svg")
            driver.execute_script("sessionStorage.setItem('vlma.token', arguments[0])", open(args.token_file).read().strip())
        driver.get(args.url)
        deadline = time.time() + args.timeout
        state = None
        while time.time() < deadline:
            state = driver.execute_script(
                "const m = document.getElementById('main'), c = document.querySelector('canvas.map-canvas');"
                "return [m && m.dataset.ready, c ? c.dataset.ready : 'none', m ? m.innerText.slice(0, 200) : '']")
            if state[0] == "error" or (state[0] == "true" and state[1] in ("true", "none")):
                break
            time.sleep(0.3)
        time.sleep(0.5)
        driver.save_screenshot(args.out)
        if not state or state[0] != "true":
            print(f"page_screenshot: the page did not load cleanly: {state}", file=sys.stderr)
            return 1
        print(f"page_screenshot: {args.out}")
        return 0
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
