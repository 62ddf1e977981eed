"""The References section and the citation links (pipeline/report/references.py).

Expected values are the seeds' own text (titles, years, DOI, reference-list entries) and
hand-written link markup, not the module's output.
"""

from __future__ import annotations

import ast
import html
import os
import re
import warnings
from pathlib import Path

import pytest

from pipeline.report.references import (
    METHOD_CITATION, METHODS, SEED_CITATION, SEEDS, cited_keys, cited_seeds, link_citations,
    method_key, references_html, seed_numbers)

ROOT = Path(__file__).resolve().parents[1]
SEEDS_DIR = Path(os.environ.get("NMES_SEEDS_DIR", ROOT.parent / "shared" / "seeds"))
needs_seeds = pytest.mark.skipif(not SEEDS_DIR.is_dir(), reason="seed texts not available")


def _flat(text: str) -> str:
    """Whitespace collapsed and list bullets dropped (an entry may wrap onto a '- ' line)."""
    return re.sub(r"\s*\n+\s*(?:- )?", " ", text)


def _seed_text(number: str) -> str:
    return (SEEDS_DIR / SEEDS[f"seed-{number}"]["file"]).read_text(encoding="utf-8")


# --- the entries -----------------------------------------------------------------------------

def test_every_seed_has_an_entry():
    assert sorted(SEEDS) == [f"seed-00{i}" for i in range(5)]
    for key, entry in SEEDS.items():
        assert entry["file"].startswith(key[-3:] + "_") and entry["file"].endswith(".txt")
        assert entry["citation"] and entry["takes"]


@needs_seeds
def test_seed_files_exist():
    for entry in SEEDS.values():
        assert (SEEDS_DIR / entry["file"]).is_file()


@needs_seeds
def test_seed_details_are_printed_in_the_seed():
    """A title, year or DOI an entry gives is in the seed's own opening text; a missing one is
    said to be missing."""
    for key, entry in SEEDS.items():
        opening = _flat(_seed_text(key[-3:])[:3000]).lower()
        if "not given" not in entry["title"]:
            assert entry["title"].lower() in opening, key
        year = entry["year"][:4]
        if year.isdigit():
            assert year in opening, key
        else:
            assert entry["year"].startswith("not given"), key
        if entry["doi"].startswith("10."):
            assert entry["doi"] in opening and entry["doi"] in entry["citation"], key
        else:
            assert "not given" in entry["doi"], key
    # the texts that print no author say so
    assert SEEDS["seed-000"]["authors"].startswith("not given")
    assert SEEDS["seed-002"]["authors"].startswith("not given")
    assert "Siebert" in _seed_text("001")[:300] and SEEDS["seed-001"]["citation"].startswith(
        "Siebert, T., Rode, C., Herzog, W., Till, O., Blickhan, R., 2007.")
    assert "doi:10.1242/jeb.128280" in SEEDS["seed-004"]["citation"]


@needs_seeds
def test_citations_quoted_from_a_seed_are_verbatim():
    quoted = {k: v for k, v in METHODS.items() if "quoted exactly" in v["source"]}
    assert {"delp-1990", "kellis-baltzopoulos-1999", "stephenson-1989", "hill-1938",
            "zajac-1989", "vincent-1995"} <= set(quoted)
    for key, entry in quoted.items():
        number = re.search(r"seed (\d{3})", entry["source"]).group(1)
        assert entry["citation"] in _flat(_seed_text(number)), key


def test_the_methods_the_brief_names_are_there():
    assert {"winter-1990", "greenhouse-geisser-1959", "mauchly-1940", "holm-1979", "cohen-1988",
            "olejnik-algina-2003", "efron-tibshirani-1993", "vallat-2018",
            "seabold-perktold-2010", "virtanen-2020", "delp-1990", "kellis-baltzopoulos-1999",
            "stephenson-1989", "hill-1938"} <= set(METHODS)
    for key, entry in METHODS.items():
        assert re.fullmatch(r"[a-z]+(-[a-z]+)*-\d{4}", key), key
        assert key[-4:] in entry["citation"], key      # the key's year is the citation's
        assert entry["used_for"] and entry["source"], key


# --- the section -----------------------------------------------------------------------------

def test_section_ids_are_unique_and_complete():
    out = references_html()
    assert out.startswith('<h2 id="references">References</h2>')
    ids = re.findall(r'\bid="([^"]+)"', out)
    assert len(ids) == len(set(ids))
    items = re.findall(r'<li id="([^"]+)"', out)
    assert items[:5] == [f"ref-seed-00{i}" for i in range(5)]
    assert set(items[5:]) == {f"ref-{k}" for k in METHODS}
    assert out.index("Source documents (seeds)") < out.index("Methods and software")
    assert out.count("<ol") == 2 and out.count('<span class="note">') == len(items)


def test_section_escapes_and_filters():
    out = references_html({"winter-1990", "seed-003", "no-such-key"})
    assert re.findall(r'<li id="([^"]+)"', out) == ["ref-seed-003", "ref-winter-1990"]
    assert "John Wiley &amp; Sons" in out                       # & escaped
    assert "<i>Biomechanics and Motor Control of Human Movement</i>" in out   # *…* → italics
    only_methods = references_html({"holm-1979"})
    assert "Source documents" not in only_methods and 'id="ref-holm-1979"' in only_methods
    doi = references_html({"seed-004"})
    assert '<a href="https://doi.org/10.1242/jeb.128280">10.1242/jeb.128280</a>' in doi


# --- the regexes -----------------------------------------------------------------------------

@pytest.mark.parametrize("text, found, numbers", [
    ("see seed 003 §4.4.4.", "seed 003 §4.4.4", ["003"]),
    ("as in seed 000 Fig. 3", "seed 000 Fig. 3", ["000"]),
    ("seeds 000 and 003 agree", "seeds 000 and 003", ["000", "003"]),
    ("the curve (cf. 000 Fig. 3B)", "000 Fig. 3B", ["000"]),
    ("moment arm (000 Eq. 2)", "000 Eq. 2", ["000"]),
    ("the kinetic model, 003 §4.2,", "003 §4.2", ["003"]),
    ("constants of 000 App. A.", "000 App. A", ["000"]),
    ("paired the points (000 §5.2–5.3)", "000 §5.2–5.3", ["000"]),
    ("Seed 003 §4.3.8 and §4.4.4 (SPSS)", "Seed 003 §4.3.8 and §4.4.4", ["003"]),
    ("003 Table 4.3.6.1 lists", "003 Table 4.3.6.1", ["003"]),
    ("seeds 000, 001 and 004", "seeds 000, 001 and 004", ["000", "001", "004"]),
])
def test_seed_citation_finds(text, found, numbers):
    matches = list(SEED_CITATION.finditer(html.escape(text)))
    assert [m.group(0) for m in matches] == [found]
    assert seed_numbers(matches[0]) == numbers


@pytest.mark.parametrize("text", [
    "100 ms", "a 1000 Hz sample rate", "p = 2.000", "1000 Fig. 3", "2.000 §4", "400 N at 320°",
    "S01/002 Fig. 3", "bootstrap_seed 20260", "(seed 0, population 10)", "Table 4.3.6.1",
    "the 000 subjects",
])
def test_seed_citation_ignores(text):
    assert SEED_CITATION.search(html.escape(text)) is None


def test_link_citations():
    def a(key, text):
        return f'<a class="cite" href="#ref-{key}">{text}</a>'
    assert link_citations("seed 003 §4.4.4") == a("seed-003", "seed 003 §4.4.4")
    assert link_citations("seeds 000 and 003") == (
        f"seeds {a('seed-000', '000')} and {a('seed-003', '003')}")
    assert link_citations("torque (cf. 000 Fig. 3B), 100 ms") == (
        f"torque (cf. {a('seed-000', '000 Fig. 3B')}), 100 ms")
    assert link_citations(html.escape("Kellis & Baltzopoulos (000 Eq. 2)")) == (
        f"{a('kellis-baltzopoulos-1999', 'Kellis &amp; Baltzopoulos')} "
        f"({a('seed-000', '000 Eq. 2')})")
    assert link_citations("residual analysis (Winter 1990; 003 §4.4.4)") == (
        f"residual analysis ({a('winter-1990', 'Winter 1990')}; {a('seed-003', '003 §4.4.4')})")
    assert link_citations("as Winter (1990) describes") == (
        f"as {a('winter-1990', 'Winter (1990)')} describes")
    assert link_citations("p (Greenhouse–Geisser), Holm: p = .072") == (
        f"p ({a('greenhouse-geisser-1959', 'Greenhouse–Geisser')}), {a('holm-1979', 'Holm')}: "
        "p = .072")
    # methods off; a seed number nmes has no seed for stays text; ambiguous names stay text
    assert link_citations("Winter 1990, 000 App. A", methods=False) == (
        f"Winter 1990, {a('seed-000', '000 App. A')}")
    assert link_citations("seed 007 §1") == "seed 007 §1"
    assert cited_seeds("seed 007 §1") == ["007"]
    plain = "the Hill model, the Delp curve, Winter&#x27;s correction, pingouin.rm_anova"
    assert link_citations(plain) == plain


def test_method_citation_keys():
    cases = {"Delp et al. (1990)": "delp-1990", "Hill (1938)": "hill-1938",
             "Mauchly": "mauchly-1940", "Pierrynowski–Morrison": "pierrynowski-morrison-1985",
             "Pierrynowski 1995": "pierrynowski-1995", "Zajac 1989": "zajac-1989",
             "Kirkup 1994": "kirkup-1994", "Vincent, 1995": "vincent-1995"}
    for text, key in cases.items():
        m = METHOD_CITATION.fullmatch(text)
        assert m is not None and method_key(m) == key, text


def test_every_link_has_a_target():
    text = html.escape("seed 000 Fig. 3, seeds 001 and 004, 002 Ch. IV, Delp et al. (1990), "
                       "Winter 1990, Holm, Mauchly, Cohen's d, pingouin, statsmodels, SciPy")
    linked = link_citations(text)
    keys = cited_keys(linked)
    assert keys == {"seed-000", "seed-001", "seed-002", "seed-004", "delp-1990", "winter-1990",
                    "holm-1979", "mauchly-1940", "cohen-1988", "vallat-2018",
                    "seabold-perktold-2010", "virtanen-2020"}
    targets = set(re.findall(r'<li id="ref-([^"]+)"', references_html(keys)))
    assert targets == keys
    # the section's own notes link only to seeds it lists
    full = references_html()
    assert cited_keys(full) <= set(re.findall(r'<li id="ref-([^"]+)"', full))


# --- the report's prose ----------------------------------------------------------------------

def _strings(path: Path) -> list[str]:
    with warnings.catch_warnings():        # another module's invalid escape is not this test's
        warnings.simplefilter("ignore")
        tree = ast.parse(path.read_text(encoding="utf-8"))
    return [n.value for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and isinstance(n.value, str)]


def test_report_prose_cites_existing_seeds():
    files = sorted(ROOT.glob("pipeline/*/report.py")) + sorted(ROOT.glob("pipeline/report/*.py"))
    assert files
    found = {}
    for path in files:
        for s in _strings(path):
            for n in cited_seeds(s):
                found.setdefault(n, []).append(path.name)
    assert {"000", "003"} <= set(found)          # the scan sees the report's citations
    missing = {n: where for n, where in found.items() if f"seed-{n}" not in SEEDS}
    assert not missing
