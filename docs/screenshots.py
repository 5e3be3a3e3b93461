"""The README's screenshot of the MLflow run table (``docs/img/mlflow_runs.png``).

Starts ``mlflow server`` on 127.0.0.1 against a finished sweep's store, opens the
experiment's run table in headless Chromium, expands the nested runs (the trials under the
sweep's parent run), saves a PNG and stops the server. Needs the ``test`` extra (Selenium)
and Debian's ``chromium`` + ``chromium-driver``::

    python docs/screenshots.py --mlflow-uri sqlite:///mlflow.db --experiment smoke
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from cast_rllib.report.browser import headless_chromium
from cast_rllib.report.mlflow_ui import mlflow_ui

OUT = Path(__file__).resolve().parent / "img" / "mlflow_runs.png"
ROW = ".ag-row"  # a row of the run table (ag-grid)
EXPAND = ".ag-row:not(.ag-row-level-1) [col-id='attributes.`Run Name`'] button"
CLOSE_ASSISTANT = "button[aria-label='Close']"
COLUMNS_MENU = "[data-testid='column-selection-dropdown']"
COLUMN_TREE = "[data-testid='column-selector-tree']"
RESIZE = ".ag-header-cell[col-id*='{}'] .ag-header-cell-resize"
WIDEN = {"Run Name": 140, "eval/episode_return_mean": 90,
         "decomposition/spearman_individual": 140}  # column -> pixels added, names in full
# shown/hidden in the Columns menu: the empty default columns out, the headline metrics in
TOGGLE_COLUMNS = ("Dataset", "Source", "Models", "eval/episode_return_mean",
                  "decomposition/spearman_individual", "env_steps")


def runs_page(ui_url: str, experiment_id: str) -> str:
    """The experiment's run table ("Model training" view, not the GenAI overview)."""
    return f"{ui_url}/#/experiments/{experiment_id}/runs?workflowType=machine_learning"


def _choose_columns(driver, wait) -> None:
    """Toggle ``TOGGLE_COLUMNS`` in the run table's Columns menu."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    driver.find_element(By.CSS_SELECTOR, COLUMNS_MENU).click()
    tree = wait.until(lambda d: d.find_element(By.CSS_SELECTOR, COLUMN_TREE))
    for name in TOGGLE_COLUMNS:
        matches = tree.find_elements(By.XPATH, f".//span[text()='{name}']")
        if not matches:
            raise SystemExit(f"no column {name!r} in the MLflow UI's Columns menu")
        driver.execute_script("arguments[0].scrollIntoView({block: 'center'})", matches[0])
        matches[0].click()
    driver.switch_to.active_element.send_keys(Keys.ESCAPE)
    wait.until(lambda d: not d.find_elements(By.CSS_SELECTOR, COLUMN_TREE))


def screenshot_runs(tracking_uri: str, experiment: str, out: Path = OUT, *, width: int = 1400,
                    height: int = 480, timeout: float = 120.0) -> Path:
    """Save ``out``: the run table of ``experiment`` with every nested run shown."""
    from mlflow.tracking import MlflowClient
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    client = MlflowClient(tracking_uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        raise SystemExit(f"no MLflow experiment {experiment!r} in {tracking_uri}")
    n_runs = len(client.search_runs([exp.experiment_id], max_results=1000))
    out.parent.mkdir(parents=True, exist_ok=True)
    with mlflow_ui(tracking_uri) as ui, headless_chromium(width, height) as driver:
        driver.get(runs_page(ui.url, exp.experiment_id))
        wait = WebDriverWait(driver, timeout)
        wait.until(lambda d: d.find_elements(By.CSS_SELECTOR, ROW))
        for button in driver.find_elements(By.CSS_SELECTOR, CLOSE_ASSISTANT):
            button.click()  # the assistant side panel covers the table's right half
        _choose_columns(driver, wait)
        for column, pixels in WIDEN.items():
            ActionChains(driver).drag_and_drop_by_offset(
                driver.find_element(By.CSS_SELECTOR, RESIZE.format(column)), pixels, 0).perform()
        for button in driver.find_elements(By.CSS_SELECTOR, EXPAND):
            button.click()  # a parent run's "+": show its trials
        wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, ROW)) >= n_runs)
        driver.execute_script("document.activeElement.blur()")  # no focus ring in the shot
        driver.save_screenshot(str(out))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mlflow-uri", default="sqlite:///mlflow.db",
                        help="the finished sweep's tracking URI (default: ./mlflow.db)")
    parser.add_argument("--experiment", default="smoke", help="MLflow experiment (sweep name)")
    parser.add_argument("--out", type=Path, default=OUT, help=f"PNG to write (default {OUT})")
    args = parser.parse_args(argv)
    print(screenshot_runs(args.mlflow_uri, args.experiment, args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
