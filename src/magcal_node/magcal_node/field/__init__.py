"""The reference field (no ROS): IGRF-14 at a site, and the ``--field`` modulus."""
