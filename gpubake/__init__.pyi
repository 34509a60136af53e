# The types of the names gpubake/__init__.py resolves lazily (PEP 561 inline stub).
from ._version import __version__ as __version__
from .api import bake as bake
from .errors import GLUnavailableError as GLUnavailableError
from .errors import GpubakeError as GpubakeError
from .errors import LayoutError as LayoutError
from .errors import OptionError as OptionError
from .errors import OutputWriteError as OutputWriteError
from .errors import SceneDataError as SceneDataError
from .errors import SceneFileError as SceneFileError
from .errors import SceneReferenceError as SceneReferenceError
from .exchange.arrays import Material as Material
from .exchange.arrays import Mesh as Mesh
from .exchange.arrays import Scene as Scene
from .options import BakeOptions as BakeOptions
from .options import build_options as build_options
from .stages import Camera as Camera

__all__: list[str]
