"""The progress lines a running study prints: runs done / failed / running, elapsed time, each run's result."""

from __future__ import annotations

import sys
import time

from pyomo_ancf.study.store import FAILED


class Progress:
    """Progress lines while a study runs: runs done / failed / running, elapsed time."""

    def __init__(self, total: int, done: int, stream=None, enabled: bool = True, every: float = 30.0):
        self.total, self.done, self.failed = total, done, 0
        self.running = {}
        self.stream = stream or sys.stdout
        self.enabled = enabled
        self.every = every
        self.t0 = time.perf_counter()
        self.last = self.t0

    def elapsed(self) -> str:
        s = int(time.perf_counter() - self.t0)
        return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"

    def head(self) -> str:
        return (f"[{self.done + self.failed:{len(str(self.total))}d}/{self.total} done, {self.failed} failed, "
                f"{len(self.running)} running, {self.elapsed()}]")

    def say(self, text: str):
        if self.enabled:
            print(text, file=self.stream, flush=True)
            self.last = time.perf_counter()

    def event(self, msg: dict):
        from pyomo_ancf.study.store import readable

        key = msg.get("key")
        if msg.get("event") == "start":
            self.running[key] = time.perf_counter()
            return
        self.running.pop(key, None)
        status = msg.get("status")
        if status in FAILED:
            self.failed += 1
        else:
            self.done += 1
        label = readable(msg.get("params") or {}, limit=64)
        bits = [status]
        if msg.get("tf") is not None:
            bits.append(f"tf = {msg['tf']:.6g} s")
        if msg.get("objective") is not None:
            bits.append(f"objective {msg['objective']:.6g}")
        if msg.get("wall") is not None:
            bits.append(f"{msg['wall']:.1f} s")
        if msg.get("error"):
            bits.append(msg["error"][:100])
        self.say(f"{self.head()}  {label}: {', '.join(bits)}")

    def tick(self):
        if time.perf_counter() - self.last >= self.every:
            self.say(self.head())

