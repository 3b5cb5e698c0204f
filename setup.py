"""For colcon (`colcon build` in a ROS 2 workspace, package.xml's ament_python): everything
else about the package is in pyproject.toml, which pip reads without this file."""

from glob import glob

from setuptools import setup
from setuptools.dist import Distribution


class ColconReadableDistribution(Distribution):
    """colcon-python-setup-py (0.2.9) reads a package's settings as repr() text and parses
    them back with ast.literal_eval; setuptools holds pyproject's `requires-python` as a
    packaging SpecifierSet, whose repr is not a literal, so colcon fails on it. Its string
    form says the same and parses."""

    def parse_config_files(self, *args, **kwargs):
        super().parse_config_files(*args, **kwargs)
        for holder in (self, self.metadata):
            if getattr(holder, "python_requires", None) is not None:
                holder.python_requires = str(holder.python_requires)


setup(
    distclass=ColconReadableDistribution,
    # What a ROS workspace expects of a package: its marker in the ament index, and package.xml.
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/cmaml_ros"]),
        ("share/cmaml_ros", ["package.xml"]),
        ("share/cmaml_ros/launch", sorted(glob("launch/*.launch.yaml"))),
        ("share/cmaml_ros/config", sorted(glob("config/*.yaml"))),
    ],
)
