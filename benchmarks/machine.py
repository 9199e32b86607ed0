"""The machine a benchmark ran on, for every row of RESULTS.md: CPU model,
the vector flags that decide fieldray's code paths, the paths it chose, and
the core count."""

from __future__ import annotations

import os
import platform

FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512vl", "neon", "asimd")


def describe() -> str:
    model, flags = platform.processor() or platform.machine(), set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip()
                if key in ("model name", "Model") and model in ("", platform.machine(),
                                                                 platform.processor()):
                    model = value.strip()
                elif key in ("flags", "Features") and not flags:
                    flags = set(value.split())
    except OSError:
        pass
    have = [f for f in FLAGS if f in flags]
    lacks = [f for f in ("avx2", "avx512f") if f not in flags and platform.machine() == "x86_64"]
    import fieldray as fr

    text = f"{model}, flags {' '.join(have) or 'unknown'}"
    if lacks:
        text += f" (no {', '.join(lacks)})"
    return f"{text}; fieldray kernels: {fr.cpu_paths()}; {os.cpu_count()} cores"


if __name__ == "__main__":
    print(describe())
