"""Pictures of frames and predictions: one BEV convention (``bev``), camera views (``cameras``), both together
(``frame``). Used by the generator's ``--show``, ``united.data.check`` and the inspection notebook."""
