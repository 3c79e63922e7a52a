# Memory bank mode (Table 5): off = no temporal cross-attention, raw = memory queue without TTM, ttm = full TTM.
mode: "off"
# frames kept in the queue (n in Eq. 2): the history frames of a training clip
queue_len: ${data.n_hist}
