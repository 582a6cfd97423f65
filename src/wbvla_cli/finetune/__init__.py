"""``wbvla finetune``: LoRA on the pretrained VLA plus the action decoder a_t = f(c_mani, c_loco, s_t)
(paper Sec. 3.1, App. C), trained on teleoperated task demonstrations; the result is a task-suite policy."""
