# Memory bank mode (Table 5): off = no temporal cross-attention, raw = memory queue without TTM, ttm = full TTM.
mode: "off"
# frames kept in the queue (n in Eq. 2)
queue_len: 1  # the paper experiments set 3 (= data.n_hist)
