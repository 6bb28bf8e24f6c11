"""The YAML configs of the entry point (``defog.yaml``), its experiments and launchers."""
