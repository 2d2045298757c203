"""Package discovery: the typer app lives in cli/ and installs as `dft_cli` (a name that cannot clash)."""

from setuptools import find_packages, setup

cli_packages = ["dft_cli" + p.removeprefix("cli") for p in find_packages(include=["cli", "cli.*"])]
setup(
    # Folders of data only (the bundled model, the fitted detector model) are named as packages of their own.
    packages=find_packages(include=["dft_data", "dft_data.*", "dft_bench", "dft_bench.*"])
    + ["dft_bench.weights", "dft_bench.weights.ablation", "dft_bench.detections.models"]
    + cli_packages,
    package_dir={"dft_cli": "cli"},
)
