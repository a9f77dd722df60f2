# No box stream (Table I rows).
stream: none
