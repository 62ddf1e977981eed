"""The example report in a real browser (headless Chromium, selenium): issue 12's DOM contract.

The checker functions return a list of problems (empty when the page is fine), each naming the
offending element, so that they also run on small hand-made pages: those tests show every
checker fails on a page with the fault it looks for, and passes a page without it.

Printing: Chromium clips content that overflows the printed page at the page's content box
(inside the margins), not at the paper's edge, so a blank right-hand margin in the PDF proves
nothing (``test_chromium_clips_print_at_the_content_box`` shows it). Overflow in print is found
instead by laying the page out with print media at the printable width and measuring elements.
"""

from __future__ import annotations

import base64
import importlib.util
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from .conftest import run_cli

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
_missing = [name for name, ok in (("chromium", os.access(CHROMIUM, os.X_OK)),
                                  ("chromedriver", os.access(CHROMEDRIVER, os.X_OK)),
                                  ("selenium", importlib.util.find_spec("selenium") is not None))
            if not ok]
if _missing:
    pytest.skip(f"the browser test needs {', '.join(_missing)} (`make test` installs them: "
                "Debian's chromium and chromium-driver, pip's selenium)", allow_module_level=True)

from selenium import webdriver  # noqa: E402
from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

EXAMPLE = Path(__file__).resolve().parents[1] / "raw" / "example"
MAX_REPORT_BYTES = 2_500_000          # 2.5 MB
A4_IN = (8.27, 11.69)                 # paper width, height
PRINT_MARGIN_IN = 0.4
CSS_PX_PER_IN = 96
PRINTABLE_WIDTH_PX = round((A4_IN[0] - 2 * PRINT_MARGIN_IN) * CSS_PX_PER_IN)   # 717
SCREEN_WIDTHS_PX = (1400, 1024)
QA_ORDER = {"fail": 0, "warn": 1, "pass": 2}
# a 1 × 1 PNG, the smallest picture a figure can hold
PNG_1PX = ("data:image/png;base64,iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mP8"
           "z8BQDwAEhQGAhKmMIQAAAABJRU5ErkJggg==")

# Names an element for a failure message: tag#id.classes (number among its tag, heading above).
DESCRIBE_JS = r"""
function describe(el) {
  const tag = el.tagName.toLowerCase();
  let s = tag + (el.id ? '#' + el.id : '');
  if (el.classList.length) s += '.' + [...el.classList].join('.');
  s += ' (' + tag + ' no. ' + ([...document.getElementsByTagName(tag)].indexOf(el) + 1);
  let heading = null;
  for (const h of document.querySelectorAll('h1,h2,h3,h4,h5,h6')) {
    if (h.compareDocumentPosition(el) & Node.DOCUMENT_POSITION_FOLLOWING) heading = h; else break;
  }
  if (heading) s += ', under "' + heading.textContent.trim().slice(0, 60) + '"';
  return s + ')';
}
"""


# ------------------------------------------------------------------ the browser and its pages

def start_browser():
    """Headless Chromium with its console log kept.

    Returns
    -------
    selenium.webdriver.Chrome
    """
    options = webdriver.ChromeOptions()
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1400,1000"):
        options.add_argument(arg)
    options.binary_location = CHROMIUM
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)


def open_page(driver, path: Path) -> list[dict]:
    """Load the HTML file ``path`` and wait for it; returns the console entries logged meanwhile.

    Parameters
    ----------
    driver : selenium.webdriver.Chrome
    path : Path

    Returns
    -------
    list of dict
        ``driver.get_log('browser')`` entries (level, message, timestamp).
    """
    driver.get_log("browser")           # drop what an earlier page logged
    driver.get(Path(path).resolve().as_uri())
    WebDriverWait(driver, 30).until(
        lambda d: d.execute_script("return document.readyState") == "complete")
    return driver.get_log("browser")


def open_all_details(driver) -> None:
    """Open every ``<details>`` and wait (up to 10 s) until every image has loaded or failed."""
    driver.execute_script("document.querySelectorAll('details').forEach(d => { d.open = true; });")
    try:
        WebDriverWait(driver, 10).until(
            lambda d: d.execute_script("return [...document.images].every(i => i.complete)"))
    except Exception:   # undecoded_images names what is still loading
        pass


def set_viewport(driver, width_px: int, height_px: int = 900, media: str = "") -> None:
    """Lay the page out ``width_px`` CSS pixels wide, with CSS media ``media`` ('' or 'print')."""
    driver.execute_cdp_cmd("Emulation.setDeviceMetricsOverride",
                           {"width": width_px, "height": height_px, "deviceScaleFactor": 1,
                            "mobile": False})
    driver.execute_cdp_cmd("Emulation.setEmulatedMedia", {"media": media})


def reset_viewport(driver) -> None:
    """Back to the window's own width and screen media."""
    driver.execute_cdp_cmd("Emulation.clearDeviceMetricsOverride", {})
    driver.execute_cdp_cmd("Emulation.setEmulatedMedia", {"media": ""})


# ------------------------------------------------------------------ the checkers

def console_errors(entries: list[dict]) -> list[str]:
    """The SEVERE console entries (uncaught errors, failed loads), as messages."""
    return [e["message"] for e in entries if e.get("level") == "SEVERE"]


def width_problems(driver, width_px: int) -> list[str]:
    """Horizontal overflow at a window ``width_px`` wide, with every ``<details>`` open.

    The page may not scroll sideways, and a ``table.data`` wider than its parent must sit in a
    ``div.table-scroll`` whose computed overflow-x is auto or scroll.
    """
    open_all_details(driver)
    set_viewport(driver, width_px)
    try:
        return driver.execute_script(DESCRIBE_JS + r"""
          const out = [], width = arguments[0], root = document.documentElement;
          const inner = window.innerWidth;
          if (inner !== width) out.push(`window is ${inner} px wide, not ${width}`);
          if (root.scrollWidth > inner)
            out.push(`page scrolls sideways: scrollWidth ${root.scrollWidth} px > ${inner} px`);
          for (const t of document.querySelectorAll('table.data')) {
            const p = t.parentElement;
            if (t.scrollWidth <= p.clientWidth) continue;
            const ox = getComputedStyle(p).overflowX;
            if (!(p.matches('div.table-scroll') && (ox === 'auto' || ox === 'scroll')))
              out.push(`${describe(t)} is ${t.scrollWidth} px wide in a ${p.clientWidth} px ` +
                       `${describe(p)} that is not a div.table-scroll with overflow-x auto ` +
                       `or scroll (overflow-x: ${ox})`);
          }
          return out;""", width_px)
    finally:
        reset_viewport(driver)


def broken_links(driver) -> list[str]:
    """``nav#contents a`` and ``a.cite`` links that are not ``#id`` of an element on the page,
    and any other same-page link (``href="#…"``: key results, the figure list) that resolves to
    nothing."""
    return driver.execute_script(DESCRIBE_JS + r"""
      const out = [];
      for (const a of document.querySelectorAll('nav#contents a, a.cite, a[href^="#"]')) {
        const href = a.getAttribute('href') || '';
        const name = `${describe(a)} "${a.textContent.trim()}" links to`;
        if (!href.startsWith('#') || href.length < 2)
          out.push(`${name} "${href}", not to #id`);
        else if (!document.getElementById(decodeURIComponent(href.slice(1))))
          out.push(`${name} ${href}: no element has that id`);
      }
      return out;""")


def undecoded_images(driver) -> list[str]:
    """Images not (yet) decoded: incomplete, or complete with no pixels (a broken source)."""
    open_all_details(driver)
    return driver.execute_script(DESCRIBE_JS + r"""
      return [...document.images].filter(i => !(i.complete && i.naturalWidth > 0))
        .map(i => describe(i) + ' alt="' + (i.getAttribute('alt') || '') + '" src="' +
                  (i.getAttribute('src') || '').slice(0, 40) + '" is not decoded');""")


def figure_caption_problems(driver) -> list[str]:
    """Figures whose ``figcaption`` is missing, empty, or not "Figure N." (N = 1, 2, … in order)."""
    return driver.execute_script(DESCRIBE_JS + r"""
      const out = [];
      [...document.querySelectorAll('figure')].forEach((f, k) => {
        const cap = f.querySelector(':scope > figcaption');
        const text = cap ? cap.textContent.trim() : '';
        const m = text.match(/^Figure (\d+)\./);
        if (!cap || !text) out.push(`${describe(f)} has no caption`);
        else if (!m)
          out.push(`${describe(f)} caption "${text.slice(0, 50)}" is not "Figure ${k + 1}. …"`);
        else if (Number(m[1]) !== k + 1)
          out.push(`${describe(f)} is figure ${k + 1} in the page but captioned "Figure ${m[1]}."`);
      });
      return out;""")


def qa_order_problems(driver) -> list[str]:
    """``details.qa-group`` missing, of an unknown status, or not in the order fail, warn, pass."""
    groups = driver.execute_script(DESCRIBE_JS + r"""
      return [...document.querySelectorAll('details.qa-group')].map(
        g => [g.dataset.status || '', `${describe(g)} data-stage="${g.dataset.stage || ''}"`]);""")
    if not groups:
        return ["no details.qa-group on the page"]
    out, rank_before = [], -1
    for status, name in groups:
        rank = QA_ORDER.get(status)
        if rank is None:
            out.append(f'{name} has data-status="{status}", not fail, warn or pass')
            continue
        if rank < rank_before:
            out.append(f"{name} ({status}) comes after a group of a later status: the order is "
                       "fail, warn, pass")
        rank_before = max(rank_before, rank)
    return out


BAD_TEXT = {"<NA>": re.compile(r"<NA>"), "NaN": re.compile(r"\bnan\b", re.IGNORECASE),
            "backtick": re.compile("`")}


def bad_text(driver) -> list[str]:
    """Visible text (every ``<details>`` open) showing ``<NA>``, the word NaN or a backtick."""
    open_all_details(driver)
    text = driver.execute_script("return document.body.innerText")
    out = []
    for name, pattern in BAD_TEXT.items():
        hits = list(pattern.finditer(text))
        if hits:
            where = "; ".join(repr(text[max(h.start() - 30, 0):h.end() + 30]) for h in hits[:3])
            out.append(f"{len(hits)} × {name} in the visible text, e.g. {where}")
    return out


def index_column_tables(driver) -> list[str]:
    """``table.data`` with an index column: empty first header cell or rows led by an empty th."""
    return driver.execute_script(DESCRIBE_JS + r"""
      const out = [];
      for (const t of document.querySelectorAll('table.data')) {
        const head = t.querySelector('thead tr, tr');
        const first = head ? head.querySelector('th, td') : null;
        const label = [...(head ? head.querySelectorAll('th, td') : [])].slice(0, 3)
          .map(c => '"' + c.textContent.trim() + '"').join(', ');
        const emptyTh = r => r.firstElementChild && r.firstElementChild.tagName === 'TH' &&
                             r.firstElementChild.textContent.trim() === '';
        if (first && first.textContent.trim() === '')
          out.push(`${describe(t)} has an empty first header cell (headers ${label})`);
        else if ([...t.querySelectorAll('tbody tr')].some(emptyTh))
          out.push(`${describe(t)} has body rows led by an empty <th> (headers ${label})`);
      }
      return out;""")


def print_overflow(driver, width_px: int = PRINTABLE_WIDTH_PX) -> list[str]:
    """What would be cut off in print: tables, figures and images wider than the printable width.

    The page is laid out with print media ``width_px`` wide (A4 less two 0.4 in margins), every
    ``<details>`` open; each ``table``, ``figure`` and ``img`` must end within
    ``document.documentElement.clientWidth`` (+1 px for rounding), and ``nav#contents`` must be
    hidden.
    """
    open_all_details(driver)
    set_viewport(driver, width_px, media="print")
    try:
        return driver.execute_script(DESCRIBE_JS + r"""
          const hide = document.createElement('style');   // paper has no scrollbar
          hide.textContent = 'html{scrollbar-width:none}';
          document.head.appendChild(hide);
          const out = [], limit = document.documentElement.clientWidth + 1;
          if (!matchMedia('print').matches) out.push('print media is not in force');
          for (const el of document.querySelectorAll('table, figure, img')) {
            const r = el.getBoundingClientRect();
            if (r.width > 0 && r.right > limit)
              out.push(`${describe(el)} ends at ${Math.round(r.right)} px, ` +
                       `past the printable width ${limit - 1} px`);
          }
          const nav = document.querySelector('nav#contents');
          if (nav && getComputedStyle(nav).display !== 'none')
            out.push(`${describe(nav)} is shown in print`);
          hide.remove();
          return out;""", width_px)
    finally:
        reset_viewport(driver)


def print_pdf(driver, pdf_path: Path) -> Path:
    """The loaded page printed by Chromium to ``pdf_path``: A4, backgrounds, 0.4 in margins."""
    pdf = driver.execute_cdp_cmd("Page.printToPDF", {
        "paperWidth": A4_IN[0], "paperHeight": A4_IN[1], "printBackground": True,
        "marginTop": PRINT_MARGIN_IN, "marginBottom": PRINT_MARGIN_IN,
        "marginLeft": PRINT_MARGIN_IN, "marginRight": PRINT_MARGIN_IN})
    pdf_path.write_bytes(base64.b64decode(pdf["data"]))
    return pdf_path


def pdf_pages(pdf_path: Path, dpi: int = 50):
    """Each page of ``pdf_path`` rasterised by ``pdftoppm`` as an (rows, columns, 3) uint8 array."""
    import numpy as np
    from PIL import Image

    prefix = pdf_path.with_suffix("")
    subprocess.run(["pdftoppm", "-r", str(dpi), "-png", str(pdf_path), str(prefix)], check=True)
    pngs = sorted(pdf_path.parent.glob(prefix.name + "-*.png"))
    return [np.asarray(Image.open(p).convert("RGB")) for p in pngs]


def right_strip_is_white(page, dpi: int, from_edge_in: float, width_in: float) -> bool:
    """Whether the strip ``width_in`` wide ending ``from_edge_in`` from the right edge is white."""
    stop = page.shape[1] - round(from_edge_in * dpi)
    return bool((page[:, stop - round(width_in * dpi):stop] == 255).all())


# ------------------------------------------------------------------ fixtures

@pytest.fixture(scope="module")
def browser():
    """One browser for the hand-made pages."""
    driver = start_browser()
    yield driver
    driver.quit()


@pytest.fixture(scope="module")
def example_report(tmp_path_factory) -> Path:
    """``nmes run`` on the bundled example study, outputs in a temporary folder: its index.html."""
    if not (EXAMPLE / "study.toml").is_file():
        pytest.skip("the bundled example study is not here")
    out = tmp_path_factory.mktemp("browser-example")
    result = run_cli(["run", EXAMPLE, "--quiet"], out)
    html = out / "reports" / "example" / "index.html"
    assert html.is_file(), f"nmes run exited {result.exit_code} with no report:\n{result.output}"
    return html


@pytest.fixture(scope="module")
def example_page(example_report):
    """A browser of its own holding the example report; yields (driver, console entries at load)."""
    driver = start_browser()
    entries = open_page(driver, example_report)
    yield driver, entries
    driver.quit()


def page(tmp_path: Path, body: str, head: str = "") -> Path:
    """A hand-made HTML file with ``body`` (and ``head``) in ``tmp_path``."""
    path = tmp_path / "page.html"
    path.write_text(f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>{head}</head>"
                    f"<body>{body}</body></html>")
    return path


GOOD_HEAD = ("<style>body{margin:0 auto;max-width:900px;font-family:sans-serif}"
             "div.table-scroll{overflow-x:auto}img{max-width:100%}"
             "@media print{nav#contents{display:none} div.table-scroll{overflow:visible}}</style>")
WIDE_TABLE = ("<table class='data' style='width:3000px'><thead><tr><th>subject</th><th>value</th>"
              "</tr></thead><tbody><tr><td>S01</td><td style='white-space:nowrap'>1.5</td></tr>"
              "</tbody></table>")
NARROW_TABLE = ("<table class='data'><thead><tr><th title='who'>subject</th>"
                "<th title='what'>torque_nm</th></tr></thead>"
                "<tbody><tr><td>S01</td><td>12.5</td></tr></tbody></table>")


def qa_group(status: str, stage: str) -> str:
    """A ``details.qa-group`` as the contract has it."""
    return (f"<details class='qa-group' data-status='{status}' data-stage='{stage}'>"
            f"<summary>{stage}: {status}</summary></details>")


def figure(n: int) -> str:
    """Figure ``n`` of the contract, holding a 1 × 1 PNG."""
    return (f"<figure id='fig-{n}'><img alt='figure {n}' src='{PNG_1PX}'>"
            f"<figcaption>Figure {n}. A caption.</figcaption></figure>")


GOOD_BODY = (
    "<nav id='contents'><a href='#key-results'>Key results</a> "
    "<a href='#references'>References</a></nav><main>"
    "<section id='s1'><details open><summary><h2 id='key-results'>Key results</h2></summary>"
    f"<div class='table-scroll'>{NARROW_TABLE}</div>"
    "<p>As in <a class='cite' href='#ref-seed-003'>seed 003 §4.4.4</a>; 12.5 is NaNo-free.</p>"
    + figure(1) + figure(2)
    + qa_group("fail", "read") + qa_group("warn", "biodex") + qa_group("warn", "read")
    + qa_group("pass", "read") +
    "</details></section><section><h2 id='references'>References</h2>"
    "<ol><li id='ref-seed-003'>Seed 003.</li></ol></section></main>")


# ------------------------------------------------------------------ the checkers on hand-made pages

def all_problems(driver, entries: list[dict]) -> list[str]:
    """Every checker's problems with the loaded page (``entries``: its console log)."""
    problems = console_errors(entries)
    for width in SCREEN_WIDTHS_PX:
        problems += width_problems(driver, width)
    for check in (broken_links, undecoded_images, figure_caption_problems, qa_order_problems,
                  bad_text, index_column_tables, print_overflow):
        problems += check(driver)
    return problems


def test_checkers_pass_a_good_page(browser, tmp_path):
    entries = open_page(browser, page(tmp_path, GOOD_BODY, GOOD_HEAD))
    assert all_problems(browser, entries) == []


def test_wide_table_in_a_scroll_box_passes_the_screen_but_not_print(browser, tmp_path):
    body = GOOD_BODY.replace(NARROW_TABLE, WIDE_TABLE)
    screen_only = GOOD_HEAD.replace("div.table-scroll{overflow:visible}", "")
    open_page(browser, page(tmp_path, body, screen_only))
    for width in SCREEN_WIDTHS_PX:
        assert width_problems(browser, width) == []
    problems = print_overflow(browser)
    assert len(problems) == 1 and problems[0].startswith("table.data (table no. 1"), problems


def test_too_wide_page_fails_the_width_and_print_checks(browser, tmp_path):
    open_page(browser, page(tmp_path, f"<h2>Wide</h2>{WIDE_TABLE}"))
    for width in SCREEN_WIDTHS_PX:
        problems = width_problems(browser, width)
        assert len(problems) == 2, problems
        assert problems[0].startswith("page scrolls sideways: scrollWidth 30")
        assert problems[1].startswith('table.data (table no. 1, under "Wide") is 3000 px wide')
    problems = print_overflow(browser)
    assert problems and problems[0].startswith('table.data (table no. 1, under "Wide") ends at 30')


def test_print_limit_is_the_printable_width_on_a_long_page(browser, tmp_path):
    """On a page long enough to scroll, the limit is still 717 px (no scrollbar on paper)."""
    tall = "<div style='height:3000px'>tall</div>"
    for width_px, fits in ((712, True), (725, False)):
        open_page(browser, page(tmp_path, f"<table id='t' style='width:{width_px}px'><tr><td>x</td>"
                                f"</tr></table>{tall}", "<style>body{margin:0}</style>"))
        problems = print_overflow(browser)
        assert (problems == []) == fits, (width_px, problems)
    assert problems[0] == "table#t (table no. 1) ends at 725 px, past the printable width 717 px"


def test_print_overflow_finds_a_wide_figure_and_a_shown_nav(browser, tmp_path):
    open_page(browser, page(tmp_path, "<nav id='contents'><a href='#f'>f</a></nav>"
                            "<figure id='f' style='width:1000px'>"
                            "<figcaption>Figure 1. Wide.</figcaption></figure>"))
    problems = print_overflow(browser)
    assert [p.split(" ")[0] for p in problems] == ["figure#f", "nav#contents"], problems


def test_console_error_is_found(browser, tmp_path):
    entries = open_page(browser, page(tmp_path, "<script>throw new Error('boom-42')</script>"))
    errors = console_errors(entries)
    assert len(errors) == 1 and "boom-42" in errors[0]


def test_broken_links_are_named(browser, tmp_path):
    open_page(browser, page(tmp_path, "<nav id='contents'><a href='#here'>here</a> "
                            "<a href='#gone'>gone</a> <a href='other.html'>other</a></nav>"
                            "<h2 id='here'>Here</h2>"
                            "<a class='cite' href='#ref-seed-999'>seed 999</a>"))
    problems = broken_links(browser)
    assert len(problems) == 3, problems
    assert problems[0].startswith('a (a no. 2) "gone" links to #gone')
    assert problems[1].startswith('a (a no. 3) "other" links to "other.html", not to #id')
    assert problems[2].startswith('a.cite (a no. 4, under "Here") "seed 999" links to #ref-seed-9')


def test_broken_image_is_found(browser, tmp_path):
    open_page(browser, page(tmp_path, f"<img alt='fine' src='{PNG_1PX}'><details><summary>s"
                            "</summary><img alt='missing' src='no-such.png'></details>"
                            "<img alt='garbled' src='data:image/png;base64,AAAA'>"))
    problems = undecoded_images(browser)
    alts = [p.split(" alt=")[1].split(" ")[0] for p in problems]
    assert alts == ['"missing"', '"garbled"'], problems


def test_figure_captions_are_checked(browser, tmp_path):
    captions = ["Figure 1. Fine.", "Figure 3. Skips 2.", "  ", "Fig. 4 abbreviated"]
    figures = "".join(f"<figure id='{k}'><figcaption>{c}</figcaption></figure>"
                      for k, c in zip("abcd", captions))
    no_caption = f"<figure id='e'><img alt='' src='{PNG_1PX}'></figure>"
    open_page(browser, page(tmp_path, figures + no_caption))
    problems = figure_caption_problems(browser)
    assert [p.split(" ")[0] for p in problems] == ["figure#b", "figure#c", "figure#d", "figure#e"]
    assert "is figure 2 in the page but captioned \"Figure 3.\"" in problems[0]


def test_qa_groups_out_of_order_or_missing_are_found(browser, tmp_path):
    groups = "".join(f"<details class='qa-group' data-status='{s}' data-stage='st{k}'></details>"
                     for k, s in enumerate(["fail", "pass", "warn", "ok"]))
    open_page(browser, page(tmp_path, groups))
    problems = qa_order_problems(browser)
    assert len(problems) == 2, problems
    assert 'data-stage="st2" (warn) comes after' in problems[0]
    assert 'data-status="ok"' in problems[1]
    open_page(browser, page(tmp_path, "<p>no groups</p>"))
    assert qa_order_problems(browser) == ["no details.qa-group on the page"]


def test_bad_text_is_found_also_in_closed_details(browser, tmp_path):
    open_page(browser, page(tmp_path, "<table class='data'><tr><th>a</th></tr><tr><td>&lt;NA&gt;"
                            "</td></tr></table><details><summary>more</summary><p>mean NaN N·m, "
                            "run `nmes`</p></details><p>Banana and NaNs are words; r = nan is not.</p>"))
    problems = bad_text(browser)
    counts = [p.split(" in ")[0] for p in problems]
    assert counts == ["1 × <NA>", "2 × NaN", "2 × backtick"], problems   # Python's nan too


def test_index_columns_are_found(browser, tmp_path):
    empty_header = ("<table class='data' id='empty-header'><thead><tr><th></th><th>a</th></tr>"
                    "</thead><tbody><tr><th>0</th><td>1</td></tr></tbody></table>")
    pandas_pivot = ("<table class='data' id='pandas-pivot'><thead><tr><th>status</th><th>stage"
                    "</th></tr></thead><tbody><tr><th></th><td>read</td></tr></tbody></table>")
    open_page(browser, page(tmp_path, empty_header + pandas_pivot + NARROW_TABLE))
    problems = index_column_tables(browser)
    names = [p.split(" ")[0] for p in problems]
    assert names == ["table#empty-header.data", "table#pandas-pivot.data"], problems


@pytest.mark.skipif(shutil.which("pdftoppm") is None, reason="needs Debian's poppler-utils")
def test_chromium_clips_print_at_the_content_box(browser, tmp_path):
    """Why the print check measures the layout, not the PDF's margin.

    A 3000 px table printed to PDF is cut off at the margin, leaving the margin white: a white
    margin cannot show that content was lost.
    """
    dpi, strip_in = 50, 0.3
    red_table = WIDE_TABLE.replace("width:3000px", "width:3000px;background:#c00")
    open_page(browser, page(tmp_path, f"<p>Before.</p>{red_table}"))
    pages = pdf_pages(print_pdf(browser, tmp_path / "wide.pdf"), dpi)
    assert len(pages) == 1 and abs(pages[0].shape[1] - A4_IN[0] * dpi) <= 1   # 8.27 in at 50 dpi
    # the right margin (last 0.3 of its 0.4 in) is white although the table was cut off ...
    assert right_strip_is_white(pages[0], dpi, 0.0, strip_in)
    # ... and the red table runs to the very edge of the content box, where it was clipped
    assert not right_strip_is_white(pages[0], dpi, PRINT_MARGIN_IN + 0.02, 0.1)
    assert print_overflow(browser) != []


# ------------------------------------------------------------------ the example report

def test_example_has_no_console_errors(example_page):
    driver, entries = example_page
    assert console_errors(entries + driver.get_log("browser")) == []


@pytest.mark.parametrize("width_px", SCREEN_WIDTHS_PX)
def test_example_fits_the_window(example_page, width_px):
    problems = width_problems(example_page[0], width_px)
    assert problems == [], "\n".join(problems)


def test_example_links_resolve(example_page):
    driver = example_page[0]
    n_nav = driver.execute_script("return document.querySelectorAll('nav#contents a').length")
    assert n_nav > 0, "no nav#contents a links"
    problems = broken_links(driver)
    assert problems == [], "\n".join(problems)


def test_example_images_are_decoded(example_page):
    driver = example_page[0]
    assert driver.execute_script("return document.images.length") > 0, "no img in the report"
    problems = undecoded_images(driver)
    assert problems == [], "\n".join(problems)


def test_example_figures_are_numbered(example_page):
    driver = example_page[0]
    assert driver.execute_script("return document.querySelectorAll('figure').length") > 0, \
        "no figure elements in the report"
    problems = figure_caption_problems(driver)
    assert problems == [], "\n".join(problems)


def test_example_qa_groups_in_order(example_page):
    problems = qa_order_problems(example_page[0])
    assert problems == [], "\n".join(problems)


def test_example_visible_text_is_clean(example_page):
    problems = bad_text(example_page[0])
    assert problems == [], "\n".join(problems)


def test_example_tables_have_no_index_column(example_page):
    problems = index_column_tables(example_page[0])
    assert problems == [], "\n".join(problems)


def test_example_report_is_small(example_report):
    size = os.path.getsize(example_report)
    assert size < MAX_REPORT_BYTES, f"{example_report.name} is {size / 1e6:.2f} MB, over 2.5 MB"


def test_example_fits_the_printed_page(example_page):
    problems = print_overflow(example_page[0])
    assert problems == [], "\n".join(problems)
