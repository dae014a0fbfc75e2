"""MkDocs hook: publish the studies' and benchmarks' reports and figures in the site.

The reports live beside the scripts that write them (``studies/<name>/report.md``,
``benchmarks/results/*.md``), outside ``docs/``. This hook adds them to the build as if they were
``docs/studies/...`` and ``docs/benchmarks/...``, so that a page can link a report or embed a
figure (``[report](studies/mep/report.md)``, ``![](studies/s_curve/s_curve.png)``) and
``mkdocs build --strict`` checks those links like any other, without a copy committed under
``docs/``. Loaded by mkdocs.yml (``hooks``); nothing in the package imports it.
"""

from __future__ import annotations

import pathlib

from mkdocs.structure.files import File, InclusionLevel

ROOT = pathlib.Path(__file__).resolve().parents[2]
#: (folder under the repository root, file patterns) published at the same path in the site.
PUBLISHED = (("studies", ("README.md", "*/report*.md", "*/*.png")),
             ("benchmarks", ("README.md", "results/*.md", "results/*.png")))


def on_files(files, config):
    for folder, patterns in PUBLISHED:
        for pattern in patterns:
            for path in sorted((ROOT / folder).glob(pattern)):
                uri = path.relative_to(ROOT).as_posix()
                if files.get_file_from_path(uri) is None:
                    # Reports not in the nav are reachable through links, without an INFO line each.
                    files.append(File.generated(config, uri, abs_src_path=str(path),
                                                inclusion=InclusionLevel.NOT_IN_NAV))
    return files
