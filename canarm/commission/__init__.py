"""Commissioning: the master's plan for each drive from the scenario's ``drives:`` section
(what to expect, what to write, in which order) in `plans`, and ``canarm eds`` in `command`.
``canarm control --configure-only`` opens a bus, so its body is `canarm.hil.command`'s.  The
SDO step machine itself is the controller's (`controller.commissioning`)."""
