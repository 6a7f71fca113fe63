"""The examples in the runtime's docstrings run and give what they show (``pytest --doctest-modules cosim/runtime``)."""

import doctest
import importlib
import pkgutil

import pytest

import cosim.runtime

MODULES = sorted(m.name for m in pkgutil.walk_packages(cosim.runtime.__path__, "cosim.runtime."))


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name):
    module = importlib.import_module(name)
    failed, _ = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert failed == 0, f"{failed} docstring example(s) of {name} failed"


def test_the_main_classes_have_examples():
    from cosim.runtime import PythonBlock, Results, System, TableSource

    finder = doctest.DocTestFinder(recurse=False)
    for obj in (System, PythonBlock, TableSource, Results):
        examples = sum(len(t.examples) for t in finder.find(obj))
        assert examples >= 2, f"{obj.__name__} has {examples} docstring examples"
