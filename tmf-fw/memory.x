/* Memory map: an STM32H743-class part, placed where qemu's mps2-an500 has memory.
 *
 *   region   STM32H743 (real)         here (qemu mps2-an500 backing)
 *   FLASH    2 MiB  @ 0x08000000      2 MiB   @ 0x00000000  ZBT SSRAM1 (4 MiB; the M7 boots from 0)
 *   DTCM     128 KiB @ 0x20000000     128 KiB @ 0x20000000  ZBT SSRAM2&3 (4 MiB from 0x20000000)
 *   AXISRAM  512 KiB @ 0x24000000     512 KiB @ 0x20100000  ZBT SSRAM2&3 (qemu has nothing at 0x24000000)
 *
 * The regions are never larger than the part's, so an image that links here fits the part.
 *
 * Placement (what an integrator would do):
 * - .data/.bss, hence the run state (a `static` in .bss: f32 RunState 114 592 B, int8
 *   Int8RunState 37 548 B), in DTCM: every
 *   multiply-accumulate reads the residual stream and K/V rows from it, and DTCM gives zero
 *   wait states with no cache in the way (fast, and timing independent of cache state).
 * - The stack in the first 128 KiB of AXI SRAM: DTCM has only ~17 KiB left beside the run
 *   state, and the one-time blob validation at boot (Model::new_checked) needs ~62 KiB of stack
 *   for its tensor-table copies. During inference the stack is small and stays in the L1
 *   D-cache. The firmware measures both peaks (whole run and inference only) by painting.
 * - The rest of AXI SRAM is free for DMA-fed camera frame buffers (the ordinary DMA controllers
 *   cannot reach DTCM); this test reads its frames from flash instead.
 */
MEMORY
{
  FLASH   : ORIGIN = 0x00000000, LENGTH = 2048K
  RAM     : ORIGIN = 0x20000000, LENGTH = 128K
  AXISRAM : ORIGIN = 0x20100000, LENGTH = 512K
}

/* Stack: top of the 128 KiB window at the start of AXI SRAM, growing down to its start
 * (cortex-m-rt's paint-stack fills exactly this window at reset). */
_stack_end = ORIGIN(AXISRAM);
_stack_start = ORIGIN(AXISRAM) + 128K;

/* The weight blob and the golden fixtures get sections of their own so that the report can
 * tell weights, test data and code apart in the ELF's section table. */
SECTIONS
{
  .tmf_weights : ALIGN(16)
  {
    KEEP(*(.tmf_weights .tmf_weights.*));
  } > FLASH

  .tmf_fixtures : ALIGN(16)
  {
    KEEP(*(.tmf_fixtures .tmf_fixtures.*));
  } > FLASH
} INSERT AFTER .rodata;
