"""Every ``spacepose COMMAND ... --flag`` written in the README, docs/ and the benchmark records names
a flag that COMMAND has, every ``section.key=value`` override in them a key of the config, and every
``python benchmarks/NAME.py --flag`` a script and an option it has: a renamed option or key must not
leave a command a user copies from them broken; and every file they link or name, and every
``spacepose.module.name`` they cite, exists."""

from __future__ import annotations

import argparse
import dataclasses
import functools
import importlib
import re
from pathlib import Path

from spacepose.cli import build_parser
from spacepose.config import Config

ROOT = Path(__file__).parents[1]
DOCUMENTS = (ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")),
             *sorted((ROOT / "benchmarks" / "results").glob("*.md")))
FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")
OVERRIDE = re.compile(r"(?<![\w./$-])([a-z_]+(?:\.[a-z_0-9]+)+)=")
# Where a command written in a code block ends: a pipe, a chained command, a shell comment.
COMMAND_END = re.compile(r"\s(?:\||&&|;|#)\s")


def command_flags() -> dict[tuple[str, ...], set[str]]:
    """{("generate",): {"--out", ...}, ("zoo", "reproduce"): {...}, ...}: each (sub)command's options."""
    flags: dict[tuple[str, ...], set[str]] = {}

    def walk(parser: argparse.ArgumentParser, path: tuple[str, ...]) -> None:
        flags[path] = {option for action in parser._actions for option in action.option_strings}
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, child in action.choices.items():
                    walk(child, path + (name,))

    walk(build_parser(), ())
    return flags


@functools.lru_cache(maxsize=None)  # read once per script, not once per flag written
def benchmark_flags(script: str) -> set[str]:
    """The options a benchmark script can take: every ``"--flag"`` string literal in its source (its
    argparse options among them), and --help."""
    path = ROOT / "benchmarks" / script
    return set(re.findall(r"[\"'](--[a-z][a-z0-9-]*)[\"']", path.read_text(encoding="utf-8"))) | {"--help"}


def written_commands(text: str, program: str = "spacepose ") -> list[str]:
    """The ``spacepose ...`` (or other ``program``) commands of a markdown text: inline code spans
    that start with one, and the lines of fenced code blocks (backslash continuations joined) from
    the program on."""
    commands = re.findall(rf"`({re.escape(program)}[^`]+)`", text)
    for block in re.findall(r"```[a-z]*\n(.*?)```", text, flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            start = line.find(program)
            if start >= 0 and not line[:start].rstrip().endswith(("/", "-", ".")):
                commands.append(COMMAND_END.split(line[start:])[0])
    return commands


def unknown_flags(command: str, flags: dict[tuple[str, ...], set[str]]) -> list[str]:
    """The flags of ``command`` that its (sub)command does not have ([] for a command not known)."""
    words = command.split()[1:]
    path: tuple[str, ...] = ()
    while words and path + (words[0],) in flags:
        path, words = path + (words[0],), words[1:]
    if not path:
        return []
    return [flag for flag in FLAG.findall(" ".join(words)) if flag not in flags[path]]


def unknown_keys(command: str) -> list[str]:
    """The dotted config overrides (``train.lr=...``) of ``command`` that name no key of ``Config``."""
    unknown = []
    for key in OVERRIDE.findall(command):
        node: object = Config()
        for part in key.split("."):
            if not (dataclasses.is_dataclass(node) and part in {f.name for f in dataclasses.fields(node)}):
                unknown.append(key)
                break
            node = getattr(node, part)
    return unknown


def test_every_flag_and_key_written_in_the_documents_exists() -> None:
    flags = command_flags()
    problems = []
    for document in DOCUMENTS:
        for command in written_commands(document.read_text(encoding="utf-8")):
            bad = unknown_flags(command, flags) + unknown_keys(command)
            if bad:
                problems.append(f"{document.relative_to(ROOT)}: {', '.join(bad)} in `{command.strip()[:120]}`")
    assert not problems, "\n".join(problems)


def test_every_flag_of_a_documented_benchmark_command_exists() -> None:
    problems = []
    for document in DOCUMENTS:
        for command in written_commands(document.read_text(encoding="utf-8"), program="python benchmarks/"):
            script = command.split()[1].removeprefix("benchmarks/")
            if not (ROOT / "benchmarks" / script).is_file():
                problems.append(f"{document.relative_to(ROOT)}: no benchmarks/{script}")
                continue
            bad = [flag for flag in FLAG.findall(command) if flag not in benchmark_flags(script)]
            if bad:
                problems.append(f"{document.relative_to(ROOT)}: {', '.join(bad)} in `{command.strip()[:120]}`")
    assert not problems, "\n".join(problems)


# A repository path written in prose or code: a top folder, then a file with one of these suffixes.
REPOSITORY_PATH = re.compile(
    r"(?<![\w/.-])((?:benchmarks|docs|src|tests|configs)/[\w./-]+\.(?:py|md|yaml|sh|png|npz|jsonl|json))(?![\w-])")


def test_every_linked_or_named_repository_file_exists() -> None:
    problems = []
    for document in DOCUMENTS:
        text = document.read_text(encoding="utf-8")
        links = [document.parent / target for target in re.findall(r"\]\(([^)#\s]+)", text)
                 if not target.startswith(("http://", "https://", "mailto:"))]
        named = [ROOT / path.rstrip(".") for path in REPOSITORY_PATH.findall(text)]
        problems += [f"{document.relative_to(ROOT)}: {path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}"
                     for path in links + named if not path.exists()]
    assert not problems, "no such file:\n" + "\n".join(problems)


def resolves(name: str) -> bool:
    """Whether a dotted ``spacepose.module.attribute`` name is a module or an attribute of one."""
    parts = name.split(".")
    for split in range(len(parts), 0, -1):
        try:
            target: object = importlib.import_module(".".join(parts[:split]))
        except ImportError:
            continue
        for attribute in parts[split:]:
            if not hasattr(target, attribute):
                return False
            target = getattr(target, attribute)
        return True
    return False


def test_every_named_module_function_and_constant_exists() -> None:
    names = {name for document in DOCUMENTS
             for name in re.findall(r"`(spacepose(?:\.\w+)+)(?:\(\))?`", document.read_text(encoding="utf-8"))}
    assert len(names) > 20
    assert not sorted(name for name in names if not resolves(name))


def test_the_checker_finds_a_renamed_flag() -> None:
    flags = command_flags()
    text = "Run `spacepose generate --out d --splits 1/1/1`, then\n```bash\nspacepose train --data d \\\n" \
           "    --out r --epochz 3   # a comment --nothing\n```\n"
    found = [unknown_flags(command, flags) for command in written_commands(text)]
    assert found == [["--splits"], ["--epochz"]]
    assert unknown_flags("spacepose zoo reproduce cpu-single-frame --out runs/zoo", flags) == []
    assert resolves("spacepose.data.augment.RANDCONV_KERNEL_SIZES") and not resolves("spacepose.data.augment.nothing")
    assert "--seeds" in benchmark_flags("domain_shift.py") and "--seedz" not in benchmark_flags("domain_shift.py")
    assert written_commands("`python benchmarks/adapt.py --shift s`", program="python benchmarks/") == [
        "python benchmarks/adapt.py --shift s"]
    assert unknown_keys("spacepose train --data d train.lr=1e-3 data.augment.randconv_prob=0.5") == []
    assert unknown_keys("spacepose train --data d train.learning_rate=1e-3 data.augment.blurr=1") == [
        "train.learning_rate", "data.augment.blurr"]
