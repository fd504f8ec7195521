"""Reading what other people give occbench, and writing what it makes, safely.

* :mod:`.safe_io`: untrusted files are ``stat``-ed first, regular files only (never a FIFO or a device),
  size-bounded reads;
* :mod:`.safe_json`: the one bounded JSON loader for untrusted files (size, nesting depth, no NaN, no duplicate
  keys);
* :mod:`.safe_pickle`: the restricted unpickler (numpy arrays and plain containers, with a budget); pickles are
  never loaded with plain :mod:`pickle`;
* :mod:`.outputs`: atomic writes, and the checks that an output path is writable and never an input.
"""
