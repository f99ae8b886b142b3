"""Rolling-resistance sub-models, chosen by ``[contact.rolling] model``; none by default."""

#: ``contact.rolling.model`` -> sub-model
ROLLING: dict = {}
