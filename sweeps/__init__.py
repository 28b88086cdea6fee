"""The shipped sweep files. setup.py installs this folder as the package
``rtobjax._sweeps`` (package data ``*.toml``), so that ``rtobjax paper`` finds
the paper's sweeps through ``importlib.resources`` in any install; this file
makes it a regular package, which editable installs need."""
