"""The bundled sample volumes, installed as the data-only package ``volrend_sample_data``.

Nothing here is code to import: :func:`volrend.data.sample_data_dir` finds this folder
with :mod:`importlib.resources`, so the files are there after a plain
``pip install volrend`` as well as in an editable checkout.  What each file is, and its
source and licence: ``README.md`` beside this file.
"""
