"""MkDocs hook: include benchmarks/README.md as it is on GitHub.

The benchmarks page embeds ``benchmarks/README.md`` with pymdownx.snippets. That file's links are relative to
``benchmarks/``: its figures (``../docs/*.png``) and its result files (``results_*``). This preprocessor runs right
after the snippets are inserted and points the figures at the same PNGs in ``docs/``, and writes the result files
as code text (they are not part of the site), so that ``mkdocs build --strict`` finds every link.
"""

from __future__ import annotations

import re

from markdown import Extension
from markdown.preprocessors import Preprocessor

FIGURE = re.compile(r"\]\(\.\./docs/([\w.-]+\.png)\)")
RESULT_FILE = re.compile(r"\[`?(results_[\w.-]+)`?\]\(results_[\w.-]+\)")


class BenchmarkLinks(Preprocessor):
    def run(self, lines: list[str]) -> list[str]:
        return [RESULT_FILE.sub(r"`benchmarks/\1`", FIGURE.sub(r"](\1)", line)) for line in lines]


class BenchmarkLinksExtension(Extension):
    def extendMarkdown(self, md):
        md.preprocessors.register(BenchmarkLinks(md), "benchmark_links", 31)  # after snippets (32)


def on_config(config, **kwargs):
    config.markdown_extensions.append(BenchmarkLinksExtension())
    return config
