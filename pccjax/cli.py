"""The ``pccjax`` command line (``pccjax --help``) and what the experiments share with it."""

from pccjax._src.app.cli import EXPERIMENTS as EXPERIMENTS
from pccjax._src.app.cli import build_parser as build_parser
from pccjax._src.app.cli import experiments_dir as experiments_dir
from pccjax._src.app.cli import load_experiment as load_experiment
from pccjax._src.app.cli import main as main
from pccjax._src.app.cli import results_table as results_table
from pccjax._src.app.cli import write_json_atomic as write_json_atomic

__all__ = ["EXPERIMENTS", "build_parser", "experiments_dir", "load_experiment", "main", "results_table",
           "write_json_atomic"]

if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
