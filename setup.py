"""Package discovery, the one thing of the build that pyproject.toml cannot say (it holds the rest).

Every package under bcjax/ is found, and the top-level assets/ folder is added as the data package
bcjax._assets (package-dir and package-data in pyproject.toml): setuptools' packages.find skips a
package that package-dir maps from another folder.
"""

from setuptools import find_packages, setup

setup(packages=[*find_packages(include=["bcjax", "bcjax.*"]), "bcjax._assets"])
