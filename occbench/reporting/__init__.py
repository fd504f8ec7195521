"""What people look at: tables, plots and voxel renders of results (pure renderers; only the CLI writes files).

* :mod:`.text`: percentages, markdown cells, the tables of intervals, comparisons, breakdowns;
* :mod:`.report`: comparison tables of result files (markdown, CSV, LaTeX booktabs) and their plots;
* :mod:`.charts`: the chart specifications (per-class bars, data scaling), drawn to PNG and SVG;
* :mod:`.render`: image, prediction and ground truth as 3D voxel views;
* :mod:`.preview`: image | depth | labels of one dataset frame (``occbench data synth-preview``).
"""
