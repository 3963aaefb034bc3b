"""Commissioning a user's rig through the real chain (docs/user-guide/commissioning.md): the commissioning file
(:mod:`.config`), the programme (:mod:`.programme`), the run through LCM and the driver
(:mod:`.chain`), the fit from the logs (:mod:`.fit`), the validation report (:mod:`.report`)
and the end-to-end demo on the virtual rig (:mod:`.demo`)."""
