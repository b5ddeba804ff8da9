# Conda / Binder environment. Kept in step with pyproject.toml by tests/test_packaging.py.
name: dg3dlab
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      # the CPU build of torch (PyPI's Linux wheel is the multi-GB CUDA one)
      - --extra-index-url https://download.pytorch.org/whl/cpu
      - torch==2.13.0
      - numpy>=1.26
      - scipy>=1.11
      - pykdtree>=1.3
      - trimesh>=4.4
      - fpsample>=0.3
      - libigl>=2.5
      - embreex>=2.17
      - rtree>=1.2
      - scikit-image>=0.22
      - kornia>=0.7
      - pyvista>=0.44
      - matplotlib>=3.8
      - ipywidgets>=8.1
      - k3d>=3.2,<4
      - tqdm>=4.66
      - pillow>=10.0
      - fast-simplification>=0.1.7
      - pytest>=8.0
      - nbmake>=1.5
      - hypothesis>=6.100
      - jupyterlab>=4.0
      - pyyaml>=6.0
      - nbconvert>=7.16
      - latex2mathml>=3.77
      - -e .
