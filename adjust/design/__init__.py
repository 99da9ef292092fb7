"""Network design and pre-analysis (Marshall 1989 ch. 7, SIMPAC reproduced): the object
and its targets, camera stations, visibility, simulated observations and expected
precision. Used by ``kembla design`` and by the renderer."""
