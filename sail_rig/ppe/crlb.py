class CRLBResult: pass
def crlb(*a, **k): raise NotImplementedError
