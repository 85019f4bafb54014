"""The scene stage: a textured mesh of the site from a map (``scene.scene_from_map``), a Gazebo world
(``sdf``) or a mesh file (``meshes``), and a ROS map sliced from a scene (``slicer``, with its
``config.SliceConfig``)."""
