"""The CAN scale: frame profile (:mod:`drivers.scale.profile`), driver
(:mod:`drivers.scale.driver`) and an emulated device (:mod:`drivers.scale.device`)."""
