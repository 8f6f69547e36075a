"""The docs are a reference, not a log: no page of docs/ nor a shipped policy's model card
says when something was measured or what it was before ("now", "before the fix", "again",
"turn 4", "Dec 21"). History belongs in CHANGELOG.md, under its version; a page says what
holds. A phrase that is the program's own text (a message it prints, quoted) is allowed
where it stands, with the reason, in ALLOWED."""

import glob
import os
import re

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAGES = sorted(
    glob.glob(os.path.join(ROOT, "docs", "*.md"))
    + glob.glob(os.path.join(ROOT, "pretrained", "*", "README.md"))
)
_MONTH = (
    r"(?:jan|feb|mar|apr|may|jun|jul|aug|sep|sept|oct|nov|dec|january|february|march|april"
    r"|june|july|august|september|october|november|december)"
)
# Case-insensitive, word-bounded.
DIARY = re.compile(
    r"\b(?:"
    r"now|today|yesterday|this time|again|"
    r"before the (?:fix|change)|earlier runs?|(?:the )?(?:first|second|third|next|last) try|"
    r"turn \d+|sessions?|fifth|sixth|seventh|issue \d+|"
    rf"\d{{4}}-\d{{2}}-\d{{2}}|{_MONTH}\.? \d{{1,2}}(?:st|nd|rd|th)?|\d{{1,2}} {_MONTH}"
    r")\b(?![.,]?\d)",
    re.I,
)
# (page, the line's text around the phrase, why it may stay): each entry used once.
ALLOWED = [
    (
        "docs/design.md",
        "run every process's command again to resume",
        "the error message of runtime/lifelines.py, quoted as the program prints it",
    ),
    (
        "docs/design.md",
        "removed, compiling the program again",
        "the warning of cli.py's compile cache, quoted as the program prints it",
    ),
]


def _allowed(page, line, match):
    """The ALLOWED entries whose text, on this line of this page, holds the phrase."""
    entries = []
    for entry in ALLOWED:
        at = line.find(entry[1]) if entry[0] == page else -1
        if at >= 0 and at <= match.start() and match.end() <= at + len(entry[1]):
            entries.append(entry)
    return entries


def _hits():
    hits = []
    for path in PAGES:
        page = os.path.relpath(path, ROOT)
        with open(path, encoding="utf-8") as f:
            for number, line in enumerate(f, 1):
                for match in DIARY.finditer(line):
                    allowed = _allowed(page, line, match)
                    hits.append((page, number, match.group(0), line.strip(), allowed))
    return hits


def test_the_docs_name_no_time_of_measurement():
    diary = [
        f"{page}:{n}: {phrase!r} in {line!r}" for page, n, phrase, line, ok in _hits() if not ok
    ]
    assert not diary, "a reference says what holds, not when:\n" + "\n".join(diary)


def test_every_allowed_phrase_is_still_there_once():
    used = [tuple(ok[0]) for *_, ok in _hits() if ok]
    assert sorted(used) == sorted(ALLOWED), "drop the ALLOWED entries nothing matches"


def test_the_pattern_finds_the_diary_and_spares_plain_words():
    found = [
        "now",
        "The benchmark now times",
        "before the fix",
        "this time",
        "ran again",
        "an earlier run",
        "turn 4",
        "the sixth session",
        "2026-12-21",
        "Dec 21",
        "21 December",
        "issue 37",
    ]
    spared = ["known", "snow", "decay 0.99", "December", "May", "a turn", "nowhere"]
    assert all(DIARY.search(text) for text in found), [t for t in found if not DIARY.search(t)]
    assert not [t for t in spared if DIARY.search(t)]
    # An allowed quotation covers its own words, not a diary word beside it.
    line = "now: run every process's command again to resume"
    left = [m.group(0) for m in DIARY.finditer(line) if not _allowed("docs/design.md", line, m)]
    assert left == ["now"]
