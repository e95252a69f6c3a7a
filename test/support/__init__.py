"""The helpers the tests share (one package; docs/testing.md lists them): child node processes
and an in-process probe (:mod:`support.ros_process`), the lock-step/offline comparisons
(:mod:`support.offline_comparison`), an independent QP formulation (:mod:`support.qp_reference`),
link states by mode shape (:mod:`support.link_states`) and a device written from
docs/hardware.md alone (:mod:`support.contract_device`, run as a script). ``pytest.ini`` puts
``test/`` on the path, so a test anywhere imports ``from support.ros_process import NodeProcess``.
Session fixtures stay in ``test/conftest.py``, where pytest looks for them."""
