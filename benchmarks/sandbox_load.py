"""The sandbox under a room of users: N headless Chromium tabs on one server for M minutes,
each tab's character pushed at random and given a new prompt every few seconds.

    python benchmarks/sandbox_load.py --tabs 8 --minutes 10 --checkpoint checkpoints/text.pt

Each tab opens the 3D view (its own session, rendered by the browser as a user's would be);
the pushes and prompts go to that tab's session through the HTTP API, as the panel's own
requests would. It prints one table: each session's real-time factor (minimum and median of
the once-a-second samples of ``/api/sessions``), the server's resident memory at the start
and the end, and every error (HTTP status other than 2xx, a tab that lost its connection, a
session that vanished). Needs Chromium (``apt-get install chromium``) and Playwright.

The tabs run on the server's own machine, where users' browsers would not: by default, once
every tab has connected, the browsers this script started are moved into a cpu cgroup of the
idle class (``cpu.idle``; where none can be made, only under the idle scheduling class
``SCHED_IDLE``), so the server is measured as it serves remote users: its sessions take the
cores first, and what they leave renders the tabs. Chromium starts processes and sets its own
threads' classes and priorities (its GPU process, which renders the tabs' WebGL in software, at
nice -8), so every process under this script is put back there once a second. It prints how long the server's threads waited runnable for a core: the
share of the cores the clients still took. ``--clients-share`` puts the tabs on equal terms with
the server (each renders WebGL in software on the same cores).
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
PROMPTS = ["a person walks forward", "a person kicks", "a person punches", "a person dances", "a person runs forward",
           "a person jumps forward", "a person spins around"]


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _descendants(root: int) -> list[int]:
    """The processes under ``root`` (from /proc)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = [], [root]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


IDLE_GROUP = "pdp-load-clients"


def _idle_cgroup() -> Path | None:
    """A cpu cgroup of the idle class (``cpu.idle = 1``, Linux 5.15+; cgroup v1's cpu controller
    or cgroup v2) for the clients, where one can be made (needs root); else None. Per-thread
    ``SCHED_IDLE`` alone did not keep Chromium off the cores: on this kernel the server's threads
    still waited 2 s runnable for every second they ran."""
    for base in (Path("/sys/fs/cgroup/cpu"), Path("/sys/fs/cgroup")):
        group = base / IDLE_GROUP
        try:
            if not (base / "cpu.shares").exists() and "cpu" not in (base / "cgroup.subtree_control").read_text():
                continue
            group.mkdir(exist_ok=True)
            (group / "cpu.idle").write_text("1")
            return group
        except OSError:
            continue
    return None


def _set_aside(root: int, skip: int, group: Path | None) -> None:
    """Every process under ``root`` (``skip``'s excepted: the server) into the idle cgroup
    ``group`` (when there is one), and each of its threads in SCHED_IDLE."""
    for pid in _descendants(root):
        if pid == skip:
            continue
        if group is not None:
            try:
                (group / "cgroup.procs").write_text(str(pid))
            except OSError:  # gone
                pass
        for task in Path(f"/proc/{pid}/task").glob("*"):
            try:
                if os.sched_getscheduler(int(task.name)) != os.SCHED_IDLE:
                    os.sched_setscheduler(int(task.name), os.SCHED_IDLE, os.sched_param(0))
            except OSError:  # gone, or not ours
                pass


def _cpu_times() -> list[int]:
    """The machine's CPU times since boot (``/proc/stat``: user, nice, system, idle, iowait, irq,
    softirq, steal), in clock ticks."""
    return [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]


def _process_cpu_s(pid: int) -> float:
    """A process's user + system CPU seconds so far (all its threads)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _schedstat(pid: int) -> dict[int, tuple[int, int]]:
    """Each thread of ``pid``: (ns on a CPU, ns runnable but waiting for one), from
    ``/proc/PID/task/TID/schedstat``."""
    out = {}
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            run, wait = (int(x) for x in (task / "schedstat").read_text().split()[:2])
        except (OSError, ValueError):
            continue
        out[int(task.name)] = (run, wait)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tabs", type=int, default=8)
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--checkpoint", default=str(ROOT / "checkpoints" / "text.pt"))
    p.add_argument("--every", type=float, default=5.0, help="seconds between a tab's prompt changes and pushes")
    p.add_argument("--unbatched", action="store_true", help="the server without batched inference, to compare")
    p.add_argument("--chromium", default=shutil.which("chromium") or "/usr/bin/chromium")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--clients-share", action="store_true",
                   help="the browsers compete with the server for the cores (default: they get only the idle time)")
    args = p.parse_args()
    from playwright.sync_api import sync_playwright

    port, api_port = _port(), _port()
    recordings = tempfile.mkdtemp(prefix="pdp-load-")
    server_log = Path(recordings) / "server.log"
    server = subprocess.Popen([sys.executable, "-m", "app.main", "--port", str(port), "--api-port", str(api_port),
                               "--checkpoint", args.checkpoint, "--max-sessions", str(args.tabs),
                               "--recordings", recordings, *(["--unbatched"] if args.unbatched else [])],
                              stdout=server_log.open("wb"), stderr=subprocess.STDOUT, cwd=ROOT)
    group = None if args.clients_share else _idle_cgroup()
    clients = ("sharing the cores" if args.clients_share else
               f"an idle cpu cgroup ({group})" if group is not None else
               "SCHED_IDLE threads (no idle cpu cgroup could be made: not root, or no cpu.idle)")
    api = httpx.Client(base_url=f"http://127.0.0.1:{api_port}", timeout=30.0)
    errors: list[str] = []
    rtf: dict[str, list[float]] = {}
    stages: dict[str, dict[str, list[float]]] = {}  # per session, per tick stage: its ms, once a second
    rng = random.Random(args.seed)
    try:
        for _ in range(240):
            try:
                if api.get("/api/health").status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.5)
        with tempfile.TemporaryDirectory() as profile, sync_playwright() as pw:
            browser = pw.chromium.launch_persistent_context(profile, executable_path=args.chromium, args=CHROMIUM_ARGS,
                                                            viewport={"width": 960, "height": 640})
            pages = []
            for _ in range(args.tabs):
                page = browser.new_page()
                page.goto(f"http://127.0.0.1:{port}", timeout=120000)
                page.get_by_text("Connected", exact=True).wait_for(timeout=120000)
                pages.append(page)
            deadline = time.time() + 120
            while len(api.get("/api/sessions").json()) < args.tabs and time.time() < deadline:
                time.sleep(0.5)
            sessions = [s["session"] for s in api.get("/api/sessions").json()]
            if len(sessions) < args.tabs:
                errors.append(f"only {len(sessions)} of {args.tabs} tabs got a session")
            # The tabs connected on equal terms (on idle time, a loading tab could starve for
            # minutes behind the sessions already running); from now on they get what is left.
            if not args.clients_share:
                _set_aside(os.getpid(), server.pid, group)
            rss_start, cpu_start, server_start = _rss_mib(server.pid), _cpu_times(), _process_cpu_s(server.pid)
            sched_start = _schedstat(server.pid)
            wall_start = time.time()
            next_action = {s: time.time() + rng.uniform(0, args.every) for s in sessions}
            end = time.time() + 60 * args.minutes
            next_sample = time.time() + 1.0
            while time.time() < end:
                now = time.time()
                for s in sessions:
                    if now >= next_action[s]:
                        next_action[s] = now + args.every
                        for route, body in (("/api/prompt", {"text": rng.choice(PROMPTS)}),
                                            ("/api/push", {"direction_deg": rng.uniform(-180, 180),
                                                           "fraction": rng.uniform(0.05, 0.2), "duration": 0.3})):
                            r = api.post(route, params={"session": s}, json=body)
                            if r.status_code // 100 != 2:
                                errors.append(f"{route} {s}: {r.status_code} {r.text[:120]}")
                if now >= next_sample:
                    next_sample = now + 1.0
                    if not args.clients_share:
                        _set_aside(os.getpid(), server.pid, group)
                    try:
                        live = {x["session"]: x for x in api.get("/api/sessions").json()}
                    except httpx.TransportError as e:  # counted; the run goes on while the server lives
                        errors.append(f"{time.strftime('%H:%M:%S')} GET /api/sessions: {type(e).__name__}: {e}")
                        if server.poll() is not None:
                            raise RuntimeError(f"the server exited ({server.returncode}); its log: {server_log}") from e
                        continue
                    for s in sessions:
                        if s not in live:
                            errors.append(f"{s} vanished")
                        elif now > end - 60 * args.minutes + 10:  # the first 10 s settle
                            rtf.setdefault(s, []).append(live[s]["real_time_factor"])
                            st = api.get("/api/state", params={"session": s}).json().get("stage_ms", {})
                            for k, v in st.items():
                                stages.setdefault(s, {}).setdefault(k, []).append(v)
                    for i, page in enumerate(pages):
                        if page.is_closed():
                            errors.append(f"tab {i} closed")
                time.sleep(0.05)
            rss_end = _rss_mib(server.pid)
            sched_end = _schedstat(server.pid)
            both = sched_start.keys() & sched_end.keys()
            ran = sum(sched_end[t][0] - sched_start[t][0] for t in both) / 1e9
            waited = sum(sched_end[t][1] - sched_start[t][1] for t in both) / 1e9
            server_share = (_process_cpu_s(server.pid) - server_start) / (time.time() - wall_start)
            machine_d = [b - a for a, b in zip(cpu_start, _cpu_times())]
            browser.close()
    finally:
        server.terminate()
        server.wait(timeout=30)
    print(f"{args.tabs} headless Chromium tabs on {Path(args.checkpoint).name} for {args.minutes:g} min "
          f"({'per-session' if args.unbatched else 'batched'} inference; tabs "
          f"{'sharing the cores' if args.clients_share else 'on idle time: ' + clients}; "
          f"{os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.2f} at the end)")
    names = ["physics", "observation", "policy", "scene", "tick"]
    print("\n| session | real-time factor, min | median | " + " | ".join(f"{n} ms, median" for n in names)
          + " |\n|---|---|---|" + "---|" * len(names))
    for s, v in rtf.items():
        ms = [float(np.median(stages.get(s, {}).get(n, [np.nan]))) for n in names]
        print(f"| {s} | {min(v):.3f} | {float(np.median(v)):.3f} | " + " | ".join(f"{x:.2f}" for x in ms) + " |")
    if rtf:  # the sessions' median minute by minute (one sample a second): a slowdown that builds shows here
        by_minute = np.array([v[: min(map(len, rtf.values()))] for v in rtf.values()])
        minutes = [by_minute[:, k:k + 60] for k in range(0, by_minute.shape[1], 60)]
        print("\nmedian real-time factor of all sessions, minute by minute: "
              + " ".join(f"{float(np.median(m)):.3f}" for m in minutes if m.size))
    busy = 1.0 - (machine_d[3] + machine_d[4]) / max(1, sum(machine_d))
    print(f"CPU: the server used {server_share:.2f} of the {os.cpu_count()} cores, the machine "
          f"{busy * os.cpu_count():.2f}; steal time {100.0 * machine_d[7] / max(1, sum(machine_d)):.1f} %")
    print(f"the server's threads ran {ran:.1f} s and waited {waited:.1f} s runnable for a core "
          f"({waited / max(ran, 1e-9):.2f} s of waiting a second run): waiting is the cores taken by others, "
          "not the server's own pacing")
    print(f"\nserver RSS: {rss_start:.0f} MiB at the start, {rss_end:.0f} MiB at the end "
          f"({100 * (rss_end / rss_start - 1):+.1f} %); errors: {len(errors)}")
    for e in errors[:20]:
        print(f"- {e}")


if __name__ == "__main__":
    main()
