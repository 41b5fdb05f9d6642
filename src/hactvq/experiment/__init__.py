"""The glue between validated params and the library: what each model stage does.

Stages stay thin: they name their matrix cell and call one function of the module of their
own, so that a stage imports exactly the library code it runs and dvc.yaml can declare it
(tests/test_dvc_pipeline.py walks the imports). These modules are the only ones that know both
`config.Params` and the models/data/training/evaluation APIs; the library below them takes
plain arguments and never reads params itself.

```
common.py    the params each training reads, fingerprints, model arguments, the low-level model
train.py     train_gcact and train_to
encode.py    encode_codes
evaluate.py  evaluate (and evaluate_argmax, evaluate_paper_rule)
```
"""
