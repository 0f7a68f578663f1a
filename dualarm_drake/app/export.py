"""Exporting block diagrams: DOT text always, SVG when Graphviz `dot` is installed.

Drake names Graphviz nodes after system ids, which depend on how many systems
the process has made; `normalized_dot` renumbers them in order of appearance
so that an export is reproducible and can be compared with the committed one.
"""

import re
import shutil
import subprocess
from pathlib import Path


def normalized_dot(system, max_depth: int = 1) -> str:
    text = system.GetGraphvizString(max_depth=max_depth)
    ids = {}

    def renumber(match):
        prefix, number = match.group(1), match.group(2)
        ids.setdefault(number, str(len(ids) + 1))
        return prefix + ids[number]

    # System ids appear as "_88", "cluster88...", "clusters88...", "s88..." .
    lines = _ID.sub(renumber, text).splitlines()
    # Edges come out in pointer order: sort each run of edge lines.
    out, run = [], []
    for line in lines + [""]:
        if " -> " in line:
            run.append(line)
            continue
        out.extend(sorted(run))
        run = []
        out.append(line)
    return "\n".join(out[:-1]) + "\n"


_ID = re.compile(r"(\b_|\bclusters|\bcluster|\bs)(\d+)")


def write_block_diagram(system, path_stem: Path, max_depth: int = 1) -> list[Path]:
    """Writes `{stem}.dot` and, if `dot` is on the PATH, `{stem}.svg`; returns the files."""
    path_stem = Path(path_stem)
    path_stem.parent.mkdir(parents=True, exist_ok=True)
    dot_path = path_stem.with_suffix(".dot")
    dot_path.write_text(normalized_dot(system, max_depth))
    written = [dot_path]
    exe = shutil.which("dot")
    if exe:
        svg_path = path_stem.with_suffix(".svg")
        subprocess.run([exe, "-Tsvg", str(dot_path), "-o", str(svg_path)], check=True)
        written.append(svg_path)
    return written
