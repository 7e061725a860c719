"""Setup script for the mre_control ROS 2 (ament_python) package."""

from glob import glob
import os
import sys

from setuptools import Extension, find_packages, setup
from setuptools.command.build_ext import build_ext

package_name = 'mre_control'

# Console scripts: executable name, module and node name agree (style.md, Packaging).
# Each node executable goes through mre_control/cli/executables.py (its NODE_MODULES
# names the module), which turns a missing dependency into one line, not a traceback.
# `ros2 run mre_control <name>` finds them through setup.cfg's script_dir / install_scripts.
CONSOLE_SCRIPTS = [
    'mre = mre_control.cli:main',
    'plant_simulator = mre_control.cli.executables:plant_simulator',
    'hysteresis_observer = mre_control.cli.executables:hysteresis_observer',
    'switching_controller = mre_control.cli.executables:switching_controller',
    'current_driver = mre_control.cli.executables:current_driver',
    'state_estimator = mre_control.cli.executables:state_estimator',
    'bag_recorder = mre_control.cli.executables:bag_recorder',
    'bag_replay = mre_control.cli.executables:bag_replay',
    'live_bridge = mre_control.cli.executables:live_bridge',
]

INSTALL_REQUIRES = [
    'numpy>=1.26,<3',
    'pyyaml>=6.0,<7',
    'mcap>=1.2,<2',                     # bags (mre_control/bag)
    'mcap-ros2-support>=0.5,<0.7',
    'rosbags>=0.11,<0.12',              # bag reading, the recorder's schemas
    'matplotlib>=3.8,<4',               # figures (mre report, mre simulate --figures)
    'scipy>=1.11,<2',                   # mre identify
    'psutil>=5.9,<8',                   # process and CPU statistics
    'foxglove-sdk>=0.30,<0.31',         # live view (mre top, live_bridge)
    'dask[distributed]>=2024.8',        # mre study / mre tune
    'optuna>=4.0,<6',
    'pyarrow>=15',                      # parquet output of the studies
]
EXTRAS_REQUIRE = {
    'ros': ['ros-jazzy-rclpy[fastrtps]>=7.1,<8', 'ros-jazzy-common-interfaces>=5.3,<6'],
    'test': ['pytest>=8', 'hypothesis>=6.100'],
    # python -m mre_control.studies.bench: Optuna's DaskStorage beside ask-and-tell
    'studies': ['optuna-integration[dask]>=5,<6'],
}

# The native control path (mre_control/native, docs/benchmarks.md "Floor"): C on rcl,
# built when a C compiler and the ROS headers are found, skipped with a warning
# otherwise (the nodes then keep rclpy's path). The headers and libraries come from the
# ROS prefixes: AMENT_PREFIX_PATH on a ROS install (colcon), the venv for the PyPI wheels.
ROS_LIBS = ['rcl', 'rmw', 'rcutils', 'rosidl_runtime_c',
            'sensor_msgs__rosidl_generator_c', 'sensor_msgs__rosidl_typesupport_c',
            'geometry_msgs__rosidl_generator_c', 'geometry_msgs__rosidl_typesupport_c',
            'std_msgs__rosidl_generator_c', 'builtin_interfaces__rosidl_generator_c']


def ros_prefixes() -> list[str]:
    """Prefixes holding rcl's headers: AMENT_PREFIX_PATH's, then this Python's (colcon
    points sys.prefix at the install prefix and keeps the venv's as sys.real_prefix)."""
    candidates = (os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
                  + [sys.prefix, getattr(sys, 'real_prefix', '')])
    return [p for p in dict.fromkeys(candidates)
            if p and os.path.isfile(os.path.join(p, 'include', 'rcl', 'rcl', 'rcl.h'))]


def native_extension(name: str) -> Extension:
    """``mre_control.native._<name>`` from ``mre_control/native/<name>.c``, on rcl."""
    prefixes = ros_prefixes()
    return Extension(
        f'mre_control.native._{name}', [f'mre_control/native/{name}.c'],
        include_dirs=sorted(d for p in prefixes for d in glob(os.path.join(p, 'include', '*'))
                            if os.path.isdir(d)),
        library_dirs=[os.path.join(p, 'lib') for p in prefixes],
        libraries=ROS_LIBS, extra_compile_args=['-O2', '-std=c11'],
        depends=['mre_control/native/ros_common.h'])


# The offline closed loop in C (mre_control/native/loop.c): plain C and libm, no ROS.
# -ffp-contract=off keeps every multiply and add separate, as in the Python reference,
# so its columns equal the Python loop's to the bit.
LOOP_EXTENSION = Extension(
    'mre_control.native._loop', ['mre_control/native/loop.c'], libraries=['m'],
    extra_compile_args=['-O2', '-std=c11', '-ffp-contract=off', '-fno-fast-math'])


class OptionalBuildExt(build_ext):
    """Builds the native extensions if it can; warns and goes on if it cannot."""

    def run(self) -> None:
        if not ros_prefixes():
            self.warn('mre_control.native: no ROS headers (include/rcl/rcl/rcl.h) under '
                      'AMENT_PREFIX_PATH or the venv; the native control path is not built')
            self.extensions = [e for e in self.extensions if e is LOOP_EXTENSION]
        try:
            super().run()
        except Exception as exc:  # no compiler, or a build error: the package still works
            self.warn(f'mre_control.native not built ({exc}); the nodes use rclpy only')

    def build_extension(self, ext: Extension) -> None:
        try:
            super().build_extension(ext)
        except Exception as exc:
            self.warn(f'{ext.name} not built ({exc}); the nodes use rclpy only')


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'config'),
         sorted(glob('config/*.yaml') + glob('config/*.json') + glob('config/*.xml'))),
        (os.path.join('share', package_name, 'launch'), sorted(glob('launch/*.py'))),
        *[(os.path.join('share', package_name, folder),
           sorted(glob(f'{folder}/*.yaml') + glob(f'{folder}/*.md')))
          for folder in ('config/studies', 'config/tune', 'config/tune/paper_roads',
                         'config/gains/tuned')],
    ],
    # Compatible ranges; the exact pins of the tested set are in requirements*.txt.
    # ROS packages (rclpy, the message packages) are the `ros` extra: on a ROS install
    # they come from apt (package.xml), in a plain venv from their PyPI builds.
    install_requires=INSTALL_REQUIRES,
    # colcon runs the tests with pytest only if the `test` extra names it.
    extras_require=EXTRAS_REQUIRE,
    ext_modules=[native_extension(n) for n in ('fastpath', 'floor')] + [LOOP_EXTENSION],
    cmdclass={'build_ext': OptionalBuildExt},
    zip_safe=False,
    maintainer='MRE Control Maintainers',
    maintainer_email='maintainers@mre-control.dev',
    description=(
        'ROS 2 node suite for semiactive vibration control of a quarter car with an '
        'MRE absorber (singularity-free switching adaptive controller).'
    ),
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': CONSOLE_SCRIPTS,
        # the mre_replay fixture for users' own tests (docs/replay.md)
        'pytest11': ['mre_replay = mre_control.testing'],
    },
)
