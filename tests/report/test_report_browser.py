"""The site in a real headless browser (Debian's chromium through chromium-driver): no console
errors, the right rows, sorting, filtering, and a route page reached from its row."""
from __future__ import annotations

import shutil
import tempfile

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not (CHROMIUM and DRIVER),
                       reason="no browser: install Debian's chromium and chromium-driver "
                              "(apt-get install chromium chromium-driver) to run this test"),
]


@pytest.fixture(scope="module")
def browser():
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed")
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="eta-bench-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    # Without these chromium waits on the network this machine may not have.
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--window-size=1300,1000", f"--user-data-dir={profile}"):
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    drv = webdriver.Chrome(service=Service(DRIVER), options=opts)
    yield drv
    drv.quit()
    shutil.rmtree(profile, ignore_errors=True)


def errors(drv) -> list[str]:
    return [e["message"] for e in drv.get_log("browser") if e["level"] == "SEVERE"]


def visible_rows(drv, table_id: str):
    from selenium.webdriver.common.by import By

    return [r for r in drv.find_elements(By.CSS_SELECTOR, f"#{table_id} tbody tr") if r.is_displayed()]


def test_leaderboard_rows_and_sort(browser, site, two_runs):
    from selenium.webdriver.common.by import By

    browser.get((site / "index.html").as_uri())
    assert errors(browser) == []
    rows = visible_rows(browser, "driving")
    assert len(rows) == 2
    heads = browser.find_elements(By.CSS_SELECTOR, "#driving thead th")
    ds_col = [h.text for h in heads].index("DS")
    for expect in (sorted, lambda v: sorted(v, reverse=True)):
        heads[ds_col].click()
        ds = [float(r.find_elements(By.TAG_NAME, "td")[ds_col].text.split()[0])
              for r in visible_rows(browser, "driving")]
        assert ds == expect(ds)
    assert len(set(ds)) == 2  # the two runs differ, so the order says something
    assert errors(browser) == []


def test_run_page_filter_sort_and_route_link(browser, smoke_site):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    from conftest import SMOKE
    from eta_bench.report.model import load_runs

    run = load_runs([str(SMOKE)])[0]
    browser.get((smoke_site / "run0" / "index.html").as_uri())
    assert errors(browser) == []
    assert len(visible_rows(browser, "routes")) == len(run.routes) == 5
    status = "Completed"
    Select(browser.find_element(By.CSS_SELECTOR, 'select[data-filter="status"]')).select_by_visible_text(status)
    shown = visible_rows(browser, "routes")
    assert len(shown) == sum(r.status == status for r in run.routes) == 3
    assert all(r.find_elements(By.TAG_NAME, "td")[4].text == status for r in shown)
    Select(browser.find_element(By.CSS_SELECTOR, 'select[data-filter="status"]')).select_by_index(0)
    Select(browser.find_element(By.CSS_SELECTOR, 'select[data-filter="abilities"]')).select_by_visible_text("Emergency_Brake")
    assert len(visible_rows(browser, "routes")) == sum(
        "Emergency_Brake" in r.abilities for r in run.routes) == 2
    Select(browser.find_element(By.CSS_SELECTOR, 'select[data-filter="abilities"]')).select_by_index(0)
    heads = browser.find_elements(By.CSS_SELECTOR, "#routes thead th")
    ds_col = [h.text for h in heads].index("DS")
    heads[ds_col].click()
    ds = [float(r.find_elements(By.TAG_NAME, "td")[ds_col].text) for r in visible_rows(browser, "routes")]
    assert ds == sorted(ds) and len(set(ds)) > 1
    # the route page from its row (the first after sorting: the lowest DS, a failed route)
    first = visible_rows(browser, "routes")[0]
    route_id = first.find_elements(By.TAG_NAME, "td")[0].text
    first.find_element(By.TAG_NAME, "a").click()
    assert browser.find_element(By.TAG_NAME, "h1").text == f"{run.name}: {route_id}"
    want = next(r for r in run.routes if r.route == route_id)
    assert f"{want.ds:.2f}" in browser.find_element(By.CSS_SELECTOR, "table.facts").text
    assert want.status.startswith("Failed") and want.status in browser.page_source
    assert browser.find_element(By.CSS_SELECTOR, 'img[alt^="trajectory"]').get_attribute("naturalWidth") != "0"
    assert errors(browser) == []
