"""Send detections to a running `embolus monitor` over HTTP, as a Doppler's export script would.

    python examples/post_detections.py [--url http://127.0.0.1:8050] [--token T] FILE.csv

FILE.csv has the columns of an emboli file: diameter_um or radius_mm, and time_s on the monitor's
clock (without it, each detection is timed on arrival). Each row is sent as one detection with an
id made of the file's name and its row number, so that a retry after a lost reply is acknowledged
by the monitor but never counted twice. Standard library only.
"""

import argparse
import csv
import json
import os
import re
import time
import urllib.error
import urllib.request


def post(url, detections, token=None, tries=5):
    """POST a list of detections to URL/api/emboli; retry on a lost connection; return the reply."""
    headers = {"Content-Type": "application/json"}
    if token:
        headers["Authorization"] = f"Bearer {token}"
    body = json.dumps(detections).encode()
    for attempt in range(tries):
        try:
            request = urllib.request.Request(f"{url}/api/emboli", data=body, headers=headers)
            with urllib.request.urlopen(request, timeout=10) as reply:
                return json.load(reply)
        except urllib.error.HTTPError as refused:  # 4xx: the monitor said why, in one line; retrying will not help
            raise SystemExit(f"refused: {json.load(refused)['error']}") from None
        except OSError:  # no answer: send the same detections again (their ids make that safe)
            time.sleep(2**attempt)
    raise SystemExit(f"no answer from {url} after {tries} tries")


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("file", help="CSV with diameter_um or radius_mm, and optionally time_s")
    p.add_argument("--url", default="http://127.0.0.1:8050")
    p.add_argument("--token", help="the monitor's --token, if it has one")
    args = p.parse_args()
    with open(args.file, newline="") as fh:
        rows = [r for r in csv.DictReader(line for line in fh if not line.startswith("#"))]
    name = re.sub(r"[^A-Za-z0-9._:-]", "_", os.path.basename(args.file))[:40]
    detections = [{"id": f"{name}-{k}", **{key: float(value) for key, value in row.items() if value}} for k, row in enumerate(rows, 1)]
    print(post(args.url, detections, args.token))


if __name__ == "__main__":
    main()
