"""The README and the docs pages work as written.

- Every ```python block of README.md and docs/*.md runs as a script: saved as ``snippet.py`` in a
  fresh temporary folder and run with ``python snippet.py`` (so the ``__main__`` guard matters, as
  it does for a user). A block that cannot run here starts with the marker line
  ``# docs: not run (REASON)``, and the reason must be given.
- Every command in a ```bash / ```sh / ```console block (and in unlabelled blocks) of README.md,
  docs/*.md and benchmarks/README.md that names ``compenv``, ``wm3c``, ``mtsac``, ``make TARGET``,
  ``python -m MODULE`` or ``python SCRIPT.py``: its subcommand's ``--help`` exits 0 and lists every
  ``--flag`` the command line uses (``make -n TARGET`` for make; the file must exist for scripts).
  Lines are read as a shell reads them: continuations joined, comments dropped, ``&&``, ``;``,
  ``|`` and ``&`` separating commands, leading ``VAR=value`` assignments skipped; in console
  blocks only ``$ `` lines are commands.
- Relative links and pictures resolve (files, and ``#anchors`` of markdown headings), in docs/notebook/ too; the README
  fits in 8 KB and shows at least one picture.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from project_paths import ROOT

BIN = Path(sys.executable).parent  # the venv's console scripts (compenv, wm3c, mtsac)
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
COMMAND_DOCS = [*DOCS, ROOT / "benchmarks" / "README.md"]
# the dated history: its links must resolve, but its commands are the ones of their day
NOTEBOOK = sorted((ROOT / "docs" / "notebook").glob("*.md"))
README_LIMIT = 8 * 1024  # bytes
NOT_RUN = re.compile(r"^#\s*docs:\s*not run\s*\((?P<reason>[^)]*)\)")
CLIS = ("compenv", "wm3c", "mtsac")
#: Subcommands with subcommands of their own (`compenv dataset record`): their help is the second's.
NESTED = {"compenv": {("dataset",)}}
SHELL_WORDS = {"do", "then", "else", "time", "!"}
FENCE = re.compile(r"^(?P<indent>\s*)(?P<fence>```+|~~~+)\s*(?P<lang>[\w+-]*)")


# --- reading markdown ---------------------------------------------------------------------------


def code_blocks(path: Path) -> list[tuple[str, int, str]]:
    """``(language, line number of the opening fence, text)`` of each fenced block of ``path``."""
    blocks, lines = [], path.read_text(encoding="utf-8").splitlines()
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        fence, lang, start, body = m["fence"], m["lang"].lower(), i + 1, []
        i += 1
        while i < len(lines) and not lines[i].strip().startswith(fence):
            body.append(lines[i])
            i += 1
        blocks.append((lang, start, "\n".join(body) + "\n"))
        i += 1
    return blocks


def prose_lines(path: Path) -> list[str]:
    """The lines of ``path`` outside fenced blocks."""
    out, fence = [], None
    for line in path.read_text(encoding="utf-8").splitlines():
        m = FENCE.match(line)
        if fence is None and m:
            fence = m["fence"]
        elif fence is not None and line.strip().startswith(fence):
            fence = None
        elif fence is None:
            out.append(line)
    return out


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for line in prose_lines(path):
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if m:
            s = slug(m.group(1))
            n = seen.get(s, 0)
            out.add(s if n == 0 else f"{s}-{n}")
            seen[s] = n + 1
    return out


def shown(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


# --- commands -----------------------------------------------------------------------------------


def shell_commands(block: str, lang: str) -> list[list[str]]:
    """The simple commands of a shell block, each as its words."""
    lines = block.splitlines()
    if lang == "console":
        lines = [ln.strip()[2:] for ln in lines if ln.strip().startswith("$ ")]
    joined, current = [], ""
    for line in lines:
        if line.rstrip().endswith("\\"):
            current += line.rstrip()[:-1] + " "
            continue
        joined.append(current + line)
        current = ""
    if current:
        joined.append(current)
    commands = []
    for line in joined:
        lexer = shlex.shlex(line, posix=True, punctuation_chars=True)
        lexer.whitespace_split = True
        lexer.commenters = "#"
        try:
            words = list(lexer)
        except ValueError as err:  # unbalanced quotes: a shell block that does not parse
            if lang == "":  # an unlabelled block may hold prose or a file tree, not commands
                continue
            raise ValueError(f"cannot parse {line!r}: {err}") from None
        command: list[str] = []
        for word in [*words, ";"]:
            if word and set(word) <= set("&|;()"):
                if command:
                    commands.append(command)
                command = []
            else:
                command.append(word)
    out = []
    for words in commands:
        while words and (words[0] in SHELL_WORDS or re.match(r"^[A-Za-z_]\w*=", words[0])):
            words = words[1:]
        if words:
            out.append(words)
    return out


def flags(words: list[str]) -> list[str]:
    """The long options a command line uses (``[--split S]`` counts as ``--split``)."""
    out = []
    for word in words:
        word = word.strip("[]")
        if word.startswith("--") and len(word) > 2:
            out.append(word.split("=", 1)[0])
    return out


def help_check(words: list[str]) -> tuple[tuple[str, ...], list[str]] | None:
    """The command that shows this command's help (``None``: not one of ours) and its flags."""
    prog = words[0].rsplit("/", 1)[-1]  # .venv/bin/compenv is compenv; the folder compenv/ is not
    if prog in CLIS:
        positional = [w for w in words[1:] if not w.startswith("-")]
        subs = positional[:2] if tuple(positional[:1]) in NESTED.get(prog, ()) else positional[:1]
        return (prog, *subs, "--help"), flags(words[1:])
    if prog == "make":
        targets = [w for w in words[1:] if not w.startswith("-") and "=" not in w]
        return ("make", "-n", *targets), []
    if re.fullmatch(r"python(3(\.\d+)?)?", prog) and len(words) > 1:
        if words[1] == "-m" and len(words) > 2:  # a module's first positional is its subcommand
            sub = next((w for w in words[3:] if not w.startswith("-")), None)
            return ("python", "-m", words[2], *([sub] if sub else []), "--help"), flags(words[3:])
        if words[1].endswith(".py"):
            return ("python", words[1], "--help"), flags(words[2:])
    if prog == "bash" and len(words) > 1 and words[1].endswith(".sh"):
        return ("bash-file", words[1]), []
    return None


def collect_commands(paths: list[Path]) -> dict[tuple[str, ...], dict]:
    """Each distinct help command, with the flags asked of it and where the docs name it."""
    found: dict[tuple[str, ...], dict] = {}
    for path in paths:
        for lang, line, text in code_blocks(path):
            if lang not in ("bash", "sh", "shell", "console", ""):
                continue
            for words in shell_commands(text, lang):
                check = help_check(words)
                if check is None:
                    continue
                key, used = check
                entry = found.setdefault(key, {"flags": set(), "where": set()})
                entry["flags"].update(used)
                entry["where"].add(f"{shown(path)}:{line}")
    return found


# One interpreter per program runs all of its subcommands' --help, through the same function as
# its console script (the entry point named in pyproject.toml), or through runpy for scripts and
# modules: importing torch once instead of once per subcommand. The installed console script itself
# is run once per program.
HELP_DRIVER = r"""
import contextlib, io, json, runpy, sys
from importlib.metadata import entry_points

jobs, out_path = json.loads(sys.argv[1]), sys.argv[2]
results = []
for kind, target, args in jobs:
    out, err, argv = io.StringIO(), io.StringIO(), sys.argv
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            if kind == "entry":
                (ep,) = entry_points(group="console_scripts", name=target)
                code = ep.load()(list(args))
            elif kind == "module":
                sys.argv = [target, *args]
                code = runpy.run_module(target, run_name="__main__", alter_sys=True) and 0
            else:  # as `python SCRIPT`: the script's folder first on sys.path
                sys.argv = [target, *args]
                sys.path.insert(0, target.rsplit("/", 1)[0])
                code = runpy.run_path(target, run_name="__main__") and 0
    except SystemExit as stop:
        code = stop.code if isinstance(stop.code, int) or stop.code is None else 1
    except BaseException as error:  # noqa: BLE001 - reported as the command's failure
        code, err = 1, io.StringIO(repr(error))
    finally:
        sys.argv = argv
    results.append({"code": code or 0, "stdout": out.getvalue(), "stderr": err.getvalue()})
with open(out_path, "w") as f:
    json.dump(results, f)
"""


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _job(key: tuple[str, ...]) -> list:
    if key[0] in CLIS:
        return ["entry", key[0], list(key[1:])]
    if key[1] == "-m":
        return ["module", key[2], list(key[3:])]
    return ["script", str(ROOT / key[1]), list(key[2:])]


def check_commands(found: dict[tuple[str, ...], dict], tmp: Path) -> list[str]:
    """Problems with these help commands: a non-zero exit, or flags their help does not list.

    ``found`` maps each help command (``collect_commands``' keys) to ``{"flags", "where"}``.
    """
    problems, helps = [], []

    def named(key):
        where = sorted(found[key].get("where", ()))
        return f"`{' '.join(key)}`" + (f" (named at {', '.join(where)})" if where else "")

    for key in found:
        if key[0] == "bash-file" or (key[0] == "python" and key[1] != "-m"):
            if not (ROOT / key[1]).is_file():
                problems.append(f"{named(key)}: no such script {key[1]}")
                continue
        if key[0] == "bash-file":
            continue
        if key[0] == "make":
            proc = subprocess.run(list(key), cwd=ROOT, capture_output=True, text=True, timeout=120, env=_env())
            if proc.returncode != 0:
                problems.append(f"{named(key)} exited {proc.returncode}: {proc.stderr[-300:]}")
            continue
        helps.append(key)
    for prog in sorted({k[0] for k in helps} & set(CLIS)):  # the installed console script itself
        proc = subprocess.run([str(BIN / prog), "--help"], capture_output=True, text=True, timeout=300, env=_env())
        if proc.returncode != 0:
            problems.append(f"`{BIN / prog} --help` exited {proc.returncode}: {proc.stderr[-300:]}")
    if helps:
        out = tmp / "helps.json"
        proc = subprocess.run(
            [sys.executable, "-c", HELP_DRIVER, json.dumps([_job(k) for k in helps]), str(out)],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=600,
            env=_env(),
        )
        assert proc.returncode == 0 and out.exists(), f"the help driver failed: {proc.stderr[-2000:]}"
        for key, result in zip(helps, json.loads(out.read_text()), strict=True):
            if result["code"] != 0:
                tail = (result["stderr"] or result["stdout"])[-400:]
                problems.append(f"{named(key)} exited {result['code']}: {tail}")
                continue
            for flag in sorted(found[key].get("flags", ())):
                if not re.search(re.escape(flag) + r"(?![\w-])", result["stdout"]):
                    problems.append(f"{named(key)}: its help lists no {flag}")
    return problems


COMMANDS = collect_commands(COMMAND_DOCS)
GROUPS = sorted({key[0] for key in COMMANDS})


def test_the_docs_name_the_commands_of_each_program():
    assert {"compenv", "wm3c", "mtsac", "make", "python"} <= set(GROUPS), GROUPS
    subcommands = {key[:2] for key in COMMANDS}
    for sub in ("train", "adapt", "adapt-all", "plot", "identify", "pretrain", "intervene", "summarize", "migrate"):
        assert ("wm3c", sub) in subcommands, f"docs show no `wm3c {sub}` command"
    assert ("mtsac", "migrate") in subcommands, "docs show no `mtsac migrate` command"
    for sub in ("list", "show", "check-split", "eval", "report", "render", "demo", "dataset", "references"):
        assert ("compenv", sub) in subcommands, f"docs show no `compenv {sub}` command"
    assert ("make", "-n", "demo") in COMMANDS and ("make", "-n", "test") in COMMANDS


@pytest.mark.parametrize("program", GROUPS)
def test_command_blocks_name_commands_that_exist(program, tmp_path):
    group = {key: entry for key, entry in COMMANDS.items() if key[0] == program}
    problems = check_commands(group, tmp_path)
    assert not problems, "\n".join(problems)


def test_the_command_check_fails_on_a_missing_subcommand_or_flag(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(
        "```bash\ncompenv no-such-subcommand --split wm3c\n"
        "compenv list --split wm3c \\\n  --no-such-flag x   # a comment --not-a-flag\n"
        "VAR=1 make no-such-target && ls\n"
        "python -m compenv.cli list --split wm3c; .venv/bin/python benchmarks/no_such.py\n```\n"
        "```console\n$ compenv show door-open\ncompenv not-a-command (output, not a command)\n```\n"
    )
    found = collect_commands([page])
    assert set(found) == {
        ("compenv", "no-such-subcommand", "--help"),
        ("compenv", "list", "--help"),
        ("make", "-n", "no-such-target"),
        ("python", "-m", "compenv.cli", "list", "--help"),
        ("python", "benchmarks/no_such.py", "--help"),
        ("compenv", "show", "--help"),
    }
    assert found[("compenv", "list", "--help")]["flags"] == {"--split", "--no-such-flag"}
    problems = check_commands(found, tmp_path)
    assert len(problems) == 4, problems
    assert any("`compenv no-such-subcommand --help`" in p and "exited 2" in p for p in problems), problems
    assert any("`make -n no-such-target`" in p for p in problems), problems
    assert any("`compenv list --help`" in p and "lists no --no-such-flag" in p for p in problems), problems
    assert any("no such script benchmarks/no_such.py" in p for p in problems), problems


# --- python blocks ------------------------------------------------------------------------------


def python_blocks() -> list[tuple[str, str]]:
    out = []
    for path in DOCS:
        for lang, line, text in code_blocks(path):
            if lang in ("python", "py"):
                out.append((f"{path.relative_to(ROOT)}:{line}", text))
    return out


PYTHON_BLOCKS = python_blocks()


def test_the_readme_has_a_python_quickstart_with_the_main_guard():
    readme = [text for where, text in PYTHON_BLOCKS if where.startswith("README.md:")]
    assert readme, "README.md has no ```python block"
    assert 'if __name__ == "__main__":' in readme[0]


@pytest.mark.slow
@pytest.mark.parametrize("where,text", PYTHON_BLOCKS, ids=[w for w, _ in PYTHON_BLOCKS])
def test_python_blocks_run_as_scripts(where, text, tmp_path):
    first = text.lstrip().splitlines()[0] if text.strip() else ""
    marker = NOT_RUN.match(first)
    if marker:
        assert marker["reason"].strip(), f"{where}: the not-run marker gives no reason"
        pytest.skip(f"{where}: {marker['reason']}")
    script = tmp_path / "snippet.py"
    script.write_text(text, encoding="utf-8")
    # the snippet's temporary files (tempfile.mkdtemp() in an example) go into the test's folder
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "TMPDIR": str(tmp_path)}
    proc = subprocess.run(
        [sys.executable, script.name], cwd=tmp_path, capture_output=True, text=True, timeout=600, env=env
    )
    assert proc.returncode == 0, f"{where} exited {proc.returncode}:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"


# --- pages whose shell blocks run ----------------------------------------------------------------
# A ```bash block whose first line is ``# docs: run`` runs (``bash -euo pipefail``, the venv's programs first
# on PATH) in one fresh folder per page, the page's run blocks in order, as a user follows the page from a
# clone's root (``examples/`` and ``leaderboards/`` are there); a ```python block whose first line is
# ``# file: NAME.py`` is written there as that file first (the blocks above each run block), so a page can
# show a file and the commands that use it.

RUN_MARK = re.compile(r"^#\s*docs:\s*run\b")
FILE_MARK = re.compile(r"^#\s*file:\s*(?P<name>[\w-]+\.py)\s*$")


def _first_line(text: str) -> str:
    return text.lstrip().splitlines()[0] if text.strip() else ""


RUN_PAGES = [
    p for p in DOCS if any(lang in ("bash", "sh") and RUN_MARK.match(_first_line(t)) for lang, _, t in code_blocks(p))
]


def run_page(page: Path, folder: Path) -> list[str]:
    """Follow ``page`` in ``folder``: write its file blocks, run its run blocks; the problems found."""
    for shipped in ("examples", "leaderboards"):  # what a user following the page from a clone's root has
        (folder / shipped).symlink_to(ROOT / shipped)
    env = {**_env(), "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", "PYTHONPATH": str(ROOT)}
    for lang, line, text in code_blocks(page):
        first = _first_line(text)
        if lang in ("python", "py") and (named := FILE_MARK.match(first)):
            (folder / named["name"]).write_text(text, encoding="utf-8")
        elif lang in ("bash", "sh") and RUN_MARK.match(first):
            proc = subprocess.run(
                ["bash", "-euo", "pipefail", "-c", text], cwd=folder, capture_output=True, text=True, timeout=900,
                env=env,
            )  # fmt: skip
            if proc.returncode != 0:
                return [f"{shown(page)}:{line} exited {proc.returncode}:\n{proc.stdout[-1500:]}\n{proc.stderr[-3000:]}"]
    return []


@pytest.mark.parametrize("page", RUN_PAGES, ids=[shown(p) for p in RUN_PAGES])
def test_run_blocks_run_in_order(page, tmp_path):
    problems = run_page(page, tmp_path)
    assert not problems, "\n".join(problems)


def test_a_failing_run_block_is_reported(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(
        "```python\n# file: helper_mod.py\nVALUE = 3\n```\n"
        "```bash\n# docs: run\npython -c 'import helper_mod; assert helper_mod.VALUE == 3'\n```\n"
        "```bash\n# docs: run\nfalse\ntrue\n```\n"
    )
    folder = tmp_path / "run"
    folder.mkdir()
    problems = run_page(page, folder)
    assert len(problems) == 1 and "page.md:9 exited 1" in problems[0], problems


# --- links, pictures, size ----------------------------------------------------------------------

LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def test_relative_links_and_pictures_resolve():
    problems = []
    for path in [*COMMAND_DOCS, *NOTEBOOK]:
        for line in prose_lines(path):
            for target in LINK.findall(re.sub(r"`[^`]*`", "", line)):
                if re.match(r"^[a-z]+:", target):
                    continue
                file_part, _, anchor = target.partition("#")
                dest = (path.parent / file_part).resolve() if file_part else path
                if not dest.exists():
                    problems.append(f"{path.relative_to(ROOT)}: {target} (no such file)")
                elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                    problems.append(f"{path.relative_to(ROOT)}: {target} (no heading #{anchor})")
    assert not problems, "\n".join(problems)


def test_the_readme_is_short_and_shows_a_picture():
    readme = ROOT / "README.md"
    size = len(readme.read_bytes())
    assert size <= README_LIMIT, f"README.md is {size} bytes, more than {README_LIMIT}"
    pictures = re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", "\n".join(prose_lines(readme)))
    assert pictures, "README.md shows no picture"
    for picture in pictures:
        assert (ROOT / picture).stat().st_size <= 300 * 1024, f"{picture} is over 300 KB"


def test_slug_and_block_reading_by_hand(tmp_path):
    assert slug("Batched acting (`batched_acting.py`)") == "batched-acting-batched_actingpy"
    assert slug('WM3C full agent, `wm3c train` and the GPU check (issue 15, "Speed")') == (
        "wm3c-full-agent-wm3c-train-and-the-gpu-check-issue-15-speed"
    )
    page = tmp_path / "p.md"
    page.write_text("# A\n```bash\n# not a heading\n```\n## A\n")
    assert anchors(page) == {"a", "a-1"}
    assert code_blocks(page) == [("bash", 2, "# not a heading\n")]
