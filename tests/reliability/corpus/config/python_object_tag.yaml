!!python/object/apply:os.system ['echo owned']
