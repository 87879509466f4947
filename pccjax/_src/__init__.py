"""pccjax's implementation, one subpackage per layer (a layer imports only the ones before it):

``common``         boxes, statuses, batching over devices and threads, progress lines
``model``          the PCC robot: parameters, segment closed forms, chain of frames, kinematics, dynamics
``actuation``      the chambers' actuation map and the force allocation (eq. 2, 9)
``control``        the controller (eq. 17), the simulator and its adjoint gradient
``planning``       constrained inverse kinematics, trajectories, workspaces
``feasibility``    scenarios, margins, the box check and search (Alg. 1, 2), certification, box growth
``identification`` parameter fitting from measured motion
``app``            the command line, the compilation cache, plotting

Nothing here is public API: the public names are re-exported by ``pccjax``,
``pccjax.identification``, ``pccjax.plotting`` and ``pccjax.cli``.
"""
