"""The bundled LLHA-Net checkpoint, installed as package data ``llha_cli.weights``
(see ``llha_cli.checkpoint.bundled_weights_path``); the model card is README.md."""
