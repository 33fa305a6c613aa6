"""The virtual scene as plain data (no GL): meshes with world poses and materials (`mesh`), the
built-in furniture catalogue (`catalogue`), meshes from files (`mesh_io`), scene files (`spec`) and
where their pieces go on the detected floor (`placement`).
"""

from core.scene.mesh import Material, VirtualMesh, VirtualScene
from core.scene.spec import SceneSpec, load_scene_spec

__all__ = ["Material", "SceneSpec", "VirtualMesh", "VirtualScene", "load_scene_spec"]
